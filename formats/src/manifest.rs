//! Comma-separated manifests: the photo list of `faceage-build photos --manifest`
//! (`data-specs/photo-manifest.md`) and of `faceage batch` (`data-specs/batch-manifest.md`).
//!
//! One record per line, fields split at commas and trimmed; there is no quoting, so a
//! field cannot hold a comma. Blank lines and lines starting with `#` are skipped, and so
//! is a first record whose first field is the header's first column name.

use std::path::Path;

use crate::container::FormatError;

/// One record of a manifest.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ManifestLine {
    /// 1-based line number in the file, for messages.
    pub line: usize,
    /// The fields, trimmed (a trailing empty field is kept: `a,b,` has three).
    pub fields: Vec<String>,
}

impl ManifestLine {
    /// Field `k`, or `None` when the line is shorter or the field is empty.
    pub fn field(&self, k: usize) -> Option<&str> {
        self.fields.get(k).map(String::as_str).filter(|f| !f.is_empty())
    }

    /// An error about this line of the manifest at `path`.
    pub fn error(&self, path: &Path, problem: impl Into<String>) -> FormatError {
        FormatError::Manifest { path: path.to_path_buf(), line: self.line, problem: problem.into() }
    }
}

/// Reads the records of the manifest at `path`; a first record whose first field is
/// `header` (case-insensitive) is the header and is skipped.
pub fn read_manifest_lines(path: &Path, header: &str) -> Result<Vec<ManifestLine>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    Ok(parse_manifest_lines(&text, header))
}

/// [`read_manifest_lines`] on the text of a manifest.
pub fn parse_manifest_lines(text: &str, header: &str) -> Vec<ManifestLine> {
    let mut out = Vec::new();
    let mut first_record = true;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim().trim_start_matches('\u{feff}');
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<String> = line.split(',').map(|f| f.trim().to_string()).collect();
        if std::mem::take(&mut first_record) && fields[0].eq_ignore_ascii_case(header) {
            continue;
        }
        out.push(ManifestLine { line: n + 1, fields });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_comments_and_blank_lines_are_skipped_and_lines_keep_their_numbers() {
        let text = "\u{feff}image, age ,to\n\n# a comment\na.png, 30 ,40 50\nb.png,61.5,,\n";
        let lines = parse_manifest_lines(text, "image");
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0].line, 4);
        assert_eq!(lines[0].fields, ["a.png", "30", "40 50"]);
        assert_eq!(lines[1].line, 5);
        assert_eq!(lines[1].fields.len(), 4);
        assert_eq!((lines[1].field(1), lines[1].field(2), lines[1].field(7)), (Some("61.5"), None, None));
        let err = lines[1].error(Path::new("m.csv"), "bad age");
        assert_eq!(err.to_string(), "m.csv: line 5: bad age");
    }

    #[test]
    fn only_the_first_record_can_be_the_header() {
        let lines = parse_manifest_lines("a.png,1\nimage,2\n", "image");
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[1].fields[0], "image");
        let lines = parse_manifest_lines("image,age\nimage,2\n", "image");
        assert_eq!(lines.len(), 1);
        assert_eq!((lines[0].line, lines[0].fields[1].as_str()), (2, "2"));
        // A photo whose name merely starts like the header is a record.
        assert_eq!(parse_manifest_lines("image_01.png,1\n", "image").len(), 1);
    }
}
