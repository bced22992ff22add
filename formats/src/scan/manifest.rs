//! `scans.csv`: one row per scan.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::{create_parent, scan_err, ScanRecord, Sex, MANIFEST_CSV, MAX_AGE};
use crate::container::{write_atomically, FormatError};

/// The columns of `scans.csv`, in the order the writer uses. The reader accepts
/// them in any order; `wrinkle_mask`, `spot_mask` and `subject` may be left out.
pub const MANIFEST_COLUMNS: [&str; 8] = ["id", "age", "sex", "mesh", "texture", "wrinkle_mask", "spot_mask", "subject"];

const REQUIRED: [&str; 5] = ["id", "age", "sex", "mesh", "texture"];

/// Splits one CSV line into fields: comma separated, fields may be double-quoted
/// (`""` inside quotes is a quote). Fields are trimmed of surrounding blanks.
fn split_fields(line: &str) -> Result<Vec<String>, String> {
    let mut fields = Vec::new();
    let mut chars = line.chars().peekable();
    loop {
        while chars.peek().is_some_and(|c| *c == ' ' || *c == '\t') {
            chars.next();
        }
        let mut field = String::new();
        if chars.peek() == Some(&'"') {
            chars.next();
            loop {
                match chars.next() {
                    None => return Err("unterminated quoted field".into()),
                    Some('"') if chars.peek() == Some(&'"') => {
                        chars.next();
                        field.push('"');
                    }
                    Some('"') => break,
                    Some(c) => field.push(c),
                }
            }
            while chars.peek().is_some_and(|c| *c == ' ' || *c == '\t') {
                chars.next();
            }
            match chars.next() {
                None => {
                    fields.push(field);
                    return Ok(fields);
                }
                Some(',') => fields.push(field),
                Some(c) => return Err(format!("unexpected \"{c}\" after a quoted field")),
            }
        } else {
            loop {
                match chars.next() {
                    None => {
                        fields.push(field.trim().to_string());
                        return Ok(fields);
                    }
                    Some(',') => break,
                    Some(c) => field.push(c),
                }
            }
            fields.push(field.trim().to_string());
        }
    }
}

/// Reads and checks `root/scans.csv` (ids unique and non-empty, ages numbers in
/// [0, 120], sex F/M/empty, every listed file exists under `root`).
pub fn read_manifest(root: &Path) -> Result<Vec<ScanRecord>, FormatError> {
    let path = root.join(MANIFEST_CSV);
    let text = std::fs::read_to_string(&path).map_err(|e| match e.kind() {
        std::io::ErrorKind::InvalidData => scan_err(&path, "not UTF-8 text"),
        _ => FormatError::io(&path, e),
    })?;
    parse_manifest(&text, root, &path)
}

fn parse_manifest(text: &str, root: &Path, path: &Path) -> Result<Vec<ScanRecord>, FormatError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l)).filter(|(_, l)| !l.trim().is_empty());
    let line_err = |n: usize, problem: String| scan_err(path, format!("line {n}: {problem}"));

    let Some((header_no, header_line)) = lines.next() else {
        return Err(scan_err(path, format!("empty file: expected the header row \"{}\"", MANIFEST_COLUMNS.join(","))));
    };
    let header = split_fields(header_line).map_err(|p| line_err(header_no, p))?;
    let mut column: HashMap<&str, usize> = HashMap::new();
    for (i, name) in header.iter().enumerate() {
        let Some(known) = MANIFEST_COLUMNS.iter().find(|c| c.eq_ignore_ascii_case(name)) else {
            return Err(line_err(
                header_no,
                format!(
                    "unknown column \"{name}\" in the header row (expected the header \"{}\")",
                    MANIFEST_COLUMNS.join(",")
                ),
            ));
        };
        if column.insert(known, i).is_some() {
            return Err(line_err(header_no, format!("column \"{known}\" appears twice in the header row")));
        }
    }
    if let Some(missing) = REQUIRED.iter().find(|c| !column.contains_key(*c)) {
        return Err(line_err(
            header_no,
            format!("header row lacks column \"{missing}\" (expected the header \"{}\")", MANIFEST_COLUMNS.join(",")),
        ));
    }

    let mut scans: Vec<ScanRecord> = Vec::new();
    let mut first_line: HashMap<String, usize> = HashMap::new();
    for (n, line) in lines {
        let fields = split_fields(line).map_err(|p| line_err(n, p))?;
        if fields.len() != header.len() {
            return Err(line_err(n, format!("{} fields, but the header has {} columns", fields.len(), header.len())));
        }
        let get = |name: &str| column.get(name).map(|&i| fields[i].as_str()).unwrap_or("");
        let id = get("id");
        if id.is_empty() {
            return Err(line_err(n, "empty id".into()));
        }
        if let Some(prev) = first_line.get(id) {
            return Err(line_err(n, format!("duplicate id \"{id}\" (first used on line {prev})")));
        }
        let age_text = get("age");
        let age: f32 = age_text
            .parse()
            .ok()
            .filter(|a: &f32| a.is_finite())
            .ok_or_else(|| line_err(n, format!("age \"{age_text}\" of scan \"{id}\" is not a number")))?;
        if !(0.0..=MAX_AGE).contains(&age) {
            return Err(line_err(n, format!("age {age} of scan \"{id}\" is outside [0, {MAX_AGE}]")));
        }
        let sex = match get("sex") {
            "" => None,
            "F" | "f" => Some(Sex::Female),
            "M" | "m" => Some(Sex::Male),
            other => return Err(line_err(n, format!("sex \"{other}\" of scan \"{id}\" is not F, M or empty"))),
        };
        let file = |name: &str, required: bool| -> Result<Option<PathBuf>, FormatError> {
            let rel = get(name);
            if rel.is_empty() {
                return if required {
                    Err(line_err(n, format!("empty {name} path for scan \"{id}\"")))
                } else {
                    Ok(None)
                };
            }
            let rel = PathBuf::from(rel);
            let full = root.join(&rel);
            if !full.is_file() {
                return Err(scan_err(
                    &full,
                    format!("file does not exist ({MANIFEST_CSV} line {n}, column {name} of scan \"{id}\")"),
                ));
            }
            Ok(Some(rel))
        };
        let record = ScanRecord {
            id: id.to_string(),
            age,
            sex,
            mesh: file("mesh", true)?.unwrap_or_default(),
            texture: file("texture", true)?.unwrap_or_default(),
            wrinkle_mask: file("wrinkle_mask", false)?,
            spot_mask: file("spot_mask", false)?,
            subject: Some(get("subject")).filter(|s| !s.is_empty()).map(str::to_string),
        };
        first_line.insert(record.id.clone(), n);
        scans.push(record);
    }
    Ok(scans)
}

/// Quotes a field when it holds a comma, a quote or surrounding blanks.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"']) || s.trim() != s {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn path_text<'a>(out: &Path, p: &'a Path) -> Result<&'a str, FormatError> {
    p.to_str().ok_or_else(|| scan_err(out, format!("path {} is not UTF-8", p.display())))
}

/// Writes `root/scans.csv` atomically (columns [`MANIFEST_COLUMNS`]). Records are
/// checked like the reader checks them, except that the files need not exist yet.
pub fn write_manifest(root: &Path, scans: &[ScanRecord]) -> Result<(), FormatError> {
    let path = root.join(MANIFEST_CSV);
    let mut text = MANIFEST_COLUMNS.join(",");
    text.push('\n');
    let mut seen = std::collections::HashSet::new();
    for s in scans {
        if s.id.trim().is_empty() || s.id.contains(['\n', '\r']) {
            return Err(scan_err(&path, format!("scan id \"{}\" is empty or holds a line break", s.id)));
        }
        if !seen.insert(s.id.as_str()) {
            return Err(scan_err(&path, format!("duplicate scan id \"{}\"", s.id)));
        }
        if !(s.age.is_finite() && (0.0..=MAX_AGE).contains(&s.age)) {
            return Err(scan_err(&path, format!("age {} of scan \"{}\" is outside [0, {MAX_AGE}]", s.age, s.id)));
        }
        let sex = match s.sex {
            None => "",
            Some(Sex::Female) => "F",
            Some(Sex::Male) => "M",
        };
        let opt = |p: &Option<PathBuf>| -> Result<String, FormatError> {
            Ok(match p {
                Some(p) => csv_field(path_text(&path, p)?),
                None => String::new(),
            })
        };
        let fields = [
            csv_field(&s.id),
            // `{}` on f32 is the shortest text that reads back to the same value.
            format!("{}", s.age),
            sex.to_string(),
            csv_field(path_text(&path, &s.mesh)?),
            csv_field(path_text(&path, &s.texture)?),
            opt(&s.wrinkle_mask)?,
            opt(&s.spot_mask)?,
            s.subject.as_deref().map(csv_field).unwrap_or_default(),
        ];
        if fields.iter().any(|f| f.contains(['\n', '\r'])) {
            return Err(scan_err(&path, format!("a field of scan \"{}\" holds a line break", s.id)));
        }
        text.push_str(&fields.join(","));
        text.push('\n');
    }
    create_parent(&path)?;
    write_atomically(&path, |w| w.write_all(text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::split_fields;

    #[test]
    fn splits_quoted_fields() {
        assert_eq!(split_fields("a, \"b,c\" ,\"d\"\"e\",").unwrap(), ["a", "b,c", "d\"e", ""]);
        assert!(split_fields("\"open").is_err());
    }
}
