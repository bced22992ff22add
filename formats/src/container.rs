//! The versioned, checksummed container of model files and truth files.
//!
//! Byte layout (all integers little-endian; see `data-specs/model-file.md`):
//!
//! ```text
//! offset  size  field
//!      0     8  magic: b"FACEAGE\0" (model) or b"FAGTRUTH" (phantom truth)
//!      8     4  format version (u32), currently FORMAT_VERSION = 9
//!     12     4  header length H (u32): bytes from offset 0 to the payload
//!     16     8  payload length P (u64)
//!     24     4  CRC32 of the payload (u32)
//!     28     2  producer length (u16), then the producer string (UTF-8)
//!      …     4  section count (u32), then per section:
//!                 name length (u16), name (UTF-8), offset (u64, from payload start), length (u64)
//!  H - 4     4  CRC32 of the header bytes [0, H - 4)
//!      H     P  payload: the sections, each one bincode-2 value (serde, standard config)
//! ```
//!
//! Checks run in this order, so each kind of damage gets its own error: magic
//! ([`FormatError::NotAModelFile`]), kind ([`FormatError::WrongKind`]), version
//! ([`FormatError::UnsupportedVersion`]), length ([`FormatError::Truncated`]),
//! header checksum ([`FormatError::CorruptHeader`]), payload checksum
//! ([`FormatError::ChecksumMismatch`]), sections ([`FormatError::MissingSection`],
//! [`FormatError::Decode`]). Unknown sections are ignored, so newer writers can add
//! sections without breaking older readers.

use std::fmt;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::model::Model;
use crate::truth::PhantomTruth;

/// Version of the container layout and of the section encodings. A reader accepts
/// exactly this version; any change that an older reader would misread bumps it.
pub const FORMAT_VERSION: u32 = 9;

/// Oldest truth-file version this build reads. The truth payload has not changed since
/// version 2 (versions 3 to 5 changed model sections only), so a phantom folder need
/// not be regenerated when the model format moves on.
pub const OLDEST_TRUTH_VERSION: u32 = 2;

/// Written into every file so that a damaged or odd file can be traced to its writer.
pub const PRODUCER: &str = concat!("faceage-formats ", env!("CARGO_PKG_VERSION"));

/// Bytes before the variable part of the header (magic, version, lengths, payload CRC).
const FIXED_HEADER: usize = 28;

/// What a container file holds; each kind has its own magic so that one is never
/// mistaken for the other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FileKind {
    /// A faceage model ([`Model`]).
    Model,
    /// Ground truth of a phantom population ([`PhantomTruth`]).
    Truth,
}

impl FileKind {
    /// The 8 bytes a file of this kind starts with.
    pub const fn magic(self) -> &'static [u8; 8] {
        match self {
            FileKind::Model => b"FACEAGE\0",
            FileKind::Truth => b"FAGTRUTH",
        }
    }

    /// The kind whose magic is `magic`, if any.
    pub fn from_magic(magic: &[u8]) -> Option<FileKind> {
        [FileKind::Model, FileKind::Truth].into_iter().find(|k| k.magic().as_slice() == magic)
    }
}

impl fmt::Display for FileKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FileKind::Model => "model file",
            FileKind::Truth => "phantom truth file",
        })
    }
}

/// Everything that can go wrong reading or writing faceage files. Each variant
/// names the file, so that the message alone tells the user what to fix.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: io::Error },
    #[error("{}: not a faceage file (unknown magic bytes)", path.display())]
    NotAModelFile { path: PathBuf },
    #[error("{}: expected a {expected}, found a {found}", path.display())]
    WrongKind { path: PathBuf, expected: FileKind, found: FileKind },
    #[error(
        "{}: format version {found} is not supported (this build reads version {supported}); \
         rebuild the file or use a matching faceage version",
        path.display()
    )]
    UnsupportedVersion { path: PathBuf, found: u32, supported: u32 },
    #[error(
        "{}: file is truncated: expected {expected_bytes} bytes, found {actual_bytes}",
        path.display()
    )]
    Truncated { path: PathBuf, expected_bytes: u64, actual_bytes: u64 },
    #[error("{}: damaged header: {problem}", path.display())]
    CorruptHeader { path: PathBuf, problem: String },
    #[error(
        "{}: file is damaged: payload checksum {computed:08x} does not match the stored {stored:08x}",
        path.display()
    )]
    ChecksumMismatch { path: PathBuf, stored: u32, computed: u32 },
    #[error("{}: required section \"{section}\" is missing", path.display())]
    MissingSection { path: PathBuf, section: String },
    #[error("{}: section \"{section}\" cannot be decoded: {message}", path.display())]
    Decode { path: PathBuf, section: String, message: String },
    #[error("section \"{section}\" cannot be encoded: {message}")]
    Encode { section: String, message: String },
    #[error("{}: {problem}", path.display())]
    Scan { path: PathBuf, problem: String },
    #[error("{}: {problem}", path.display())]
    Landmarks { path: PathBuf, problem: String },
    #[error("{}: line {line}: {problem}", path.display())]
    Manifest { path: PathBuf, line: usize, problem: String },
}

impl FormatError {
    /// The file the error is about (every variant but [`FormatError::Encode`] has one).
    pub fn path(&self) -> Option<&Path> {
        match self {
            FormatError::Io { path, .. }
            | FormatError::NotAModelFile { path }
            | FormatError::WrongKind { path, .. }
            | FormatError::UnsupportedVersion { path, .. }
            | FormatError::Truncated { path, .. }
            | FormatError::CorruptHeader { path, .. }
            | FormatError::ChecksumMismatch { path, .. }
            | FormatError::MissingSection { path, .. }
            | FormatError::Decode { path, .. }
            | FormatError::Scan { path, .. }
            | FormatError::Landmarks { path, .. }
            | FormatError::Manifest { path, .. } => Some(path),
            FormatError::Encode { .. } => None,
        }
    }

    /// An I/O error about `path`.
    pub fn io(path: &Path, source: io::Error) -> FormatError {
        FormatError::Io { path: path.to_path_buf(), source }
    }
}

/// One section as listed in the header.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct SectionInfo {
    pub name: String,
    /// Byte offset from the start of the payload.
    pub offset: u64,
    /// Length in bytes.
    pub length: u64,
}

/// What [`inspect`] reports about a container file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FileSummary {
    pub kind: FileKind,
    pub format_version: u32,
    pub producer: String,
    pub sections: Vec<SectionInfo>,
    /// Bytes of header (the payload starts here).
    pub header_bytes: u64,
    pub payload_bytes: u64,
    pub file_bytes: u64,
    /// The payload CRC32 stored in the header (it was verified by [`inspect`]).
    pub checksum: u32,
}

// ---------------------------------------------------------------------------
// Atomic writing
// ---------------------------------------------------------------------------

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `path` atomically: `write` fills a temporary file in the same directory,
/// which is flushed, fsynced and renamed over `path`. On any error the temporary file
/// is removed and an existing `path` is left untouched, so a crash or a full disk
/// never leaves a half-written output. Every faceage output goes through this.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> Result<(), FormatError> {
    let file_name = path.file_name().ok_or_else(|| FormatError::Io {
        path: path.to_path_buf(),
        source: io::Error::new(io::ErrorKind::InvalidInput, "output path has no file name"),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(".tmp-{}-{}", std::process::id(), TMP_COUNTER.fetch_add(1, Ordering::Relaxed)));
    let tmp = dir.join(tmp_name);

    let result = (|| -> io::Result<()> {
        let file = File::options().write(true).create_new(true).open(&tmp)?;
        let mut writer = BufWriter::with_capacity(1 << 20, file);
        write(&mut writer)?;
        let file = writer.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    match result {
        Ok(()) => {
            // Make the rename durable; not all platforms can open a directory, so best-effort.
            if let Ok(d) = File::open(&dir) {
                let _ = d.sync_all();
            }
            Ok(())
        }
        Err(source) => {
            let _ = std::fs::remove_file(&tmp);
            Err(FormatError::Io { path: path.to_path_buf(), source })
        }
    }
}

// ---------------------------------------------------------------------------
// Sections
// ---------------------------------------------------------------------------

fn bincode_config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// Encodes one value as a section payload.
fn encode_section<T: Serialize>(name: &str, value: &T) -> Result<(String, Vec<u8>), FormatError> {
    let bytes = bincode::serde::encode_to_vec(value, bincode_config())
        .map_err(|e| FormatError::Encode { section: name.to_string(), message: e.to_string() })?;
    Ok((name.to_string(), bytes))
}

/// A parsed, checksum-verified container held in memory.
struct Container<'a> {
    path: &'a Path,
    summary: FileSummary,
    payload: &'a [u8],
}

impl<'a> Container<'a> {
    fn section_bytes(&self, name: &str) -> Option<&'a [u8]> {
        self.summary.sections.iter().find(|s| s.name == name).map(|s| {
            // Bounds were checked in `parse`.
            &self.payload[s.offset as usize..(s.offset + s.length) as usize]
        })
    }

    fn decode<T: DeserializeOwned>(&self, name: &str) -> Result<Option<T>, FormatError> {
        let Some(bytes) = self.section_bytes(name) else { return Ok(None) };
        let decode_err =
            |message: String| FormatError::Decode { path: self.path.to_path_buf(), section: name.to_string(), message };
        let (value, used) = bincode::serde::decode_from_slice::<T, _>(bytes, bincode_config())
            .map_err(|e| decode_err(e.to_string()))?;
        if used != bytes.len() {
            return Err(decode_err(format!(
                "{} trailing bytes after the value ({} bytes)",
                bytes.len() - used,
                bytes.len()
            )));
        }
        Ok(Some(value))
    }

    fn require<T: DeserializeOwned>(&self, name: &str) -> Result<T, FormatError> {
        self.decode(name)?
            .ok_or_else(|| FormatError::MissingSection { path: self.path.to_path_buf(), section: name.to_string() })
    }
}

/// Serialises a container of `kind` with the given sections into `out`.
fn write_container(out: &mut impl Write, kind: FileKind, sections: &[(String, Vec<u8>)]) -> io::Result<()> {
    let mut header = Vec::with_capacity(256);
    header.extend_from_slice(kind.magic());
    header.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    header.extend_from_slice(&0u32.to_le_bytes()); // header length, patched below
    let payload_len: u64 = sections.iter().map(|(_, b)| b.len() as u64).sum();
    header.extend_from_slice(&payload_len.to_le_bytes());
    let mut crc = crc32fast::Hasher::new();
    for (_, bytes) in sections {
        crc.update(bytes);
    }
    header.extend_from_slice(&crc.finalize().to_le_bytes());
    push_str(&mut header, PRODUCER)?;
    let count = u32::try_from(sections.len()).map_err(|_| invalid("too many sections"))?;
    header.extend_from_slice(&count.to_le_bytes());
    let mut offset = 0u64;
    for (name, bytes) in sections {
        push_str(&mut header, name)?;
        header.extend_from_slice(&offset.to_le_bytes());
        header.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
        offset += bytes.len() as u64;
    }
    let header_len = u32::try_from(header.len() + 4).map_err(|_| invalid("header too long"))?;
    header[12..16].copy_from_slice(&header_len.to_le_bytes());
    let header_crc = crc32fast::hash(&header);
    header.extend_from_slice(&header_crc.to_le_bytes());
    out.write_all(&header)?;
    for (_, bytes) in sections {
        out.write_all(bytes)?;
    }
    Ok(())
}

fn invalid(msg: &str) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, msg.to_string())
}

fn push_str(header: &mut Vec<u8>, s: &str) -> io::Result<()> {
    let len = u16::try_from(s.len()).map_err(|_| invalid("name longer than 65535 bytes"))?;
    header.extend_from_slice(&len.to_le_bytes());
    header.extend_from_slice(s.as_bytes());
    Ok(())
}

/// Bounds-checked little-endian reader over the header.
struct HeaderReader<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl<'a> HeaderReader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], FormatError> {
        let end =
            self.pos.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or_else(|| FormatError::CorruptHeader {
                path: self.path.to_path_buf(),
                problem: format!("{what} runs past the end of the header"),
            })?;
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u16(&mut self, what: &str) -> Result<u16, FormatError> {
        let b = self.take(2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self, what: &str) -> Result<u32, FormatError> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self, what: &str) -> Result<u64, FormatError> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    fn string(&mut self, what: &str) -> Result<String, FormatError> {
        let len = self.u16(what)? as usize;
        let b = self.take(len, what)?;
        String::from_utf8(b.to_vec()).map_err(|_| FormatError::CorruptHeader {
            path: self.path.to_path_buf(),
            problem: format!("{what} is not UTF-8"),
        })
    }
}

fn le_u32(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

fn le_u64(b: &[u8]) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[..8]);
    u64::from_le_bytes(a)
}

/// Parses and verifies a container; `expected` is the kind the caller wants (None: any).
fn parse<'a>(bytes: &'a [u8], path: &'a Path, expected: Option<FileKind>) -> Result<Container<'a>, FormatError> {
    let actual = bytes.len() as u64;
    let truncated =
        |expected_bytes: u64| FormatError::Truncated { path: path.to_path_buf(), expected_bytes, actual_bytes: actual };
    // Magic. A file shorter than the magic that starts like one is a truncated file.
    if bytes.len() < 8 {
        let is_prefix =
            !bytes.is_empty() && [FileKind::Model, FileKind::Truth].iter().any(|k| k.magic().starts_with(bytes));
        return Err(if is_prefix {
            truncated(FIXED_HEADER as u64)
        } else {
            FormatError::NotAModelFile { path: path.to_path_buf() }
        });
    }
    let kind =
        FileKind::from_magic(&bytes[..8]).ok_or_else(|| FormatError::NotAModelFile { path: path.to_path_buf() })?;
    if let Some(expected) = expected {
        if kind != expected {
            return Err(FormatError::WrongKind { path: path.to_path_buf(), expected, found: kind });
        }
    }
    if bytes.len() < 12 {
        return Err(truncated(FIXED_HEADER as u64));
    }
    let version = le_u32(&bytes[8..12]);
    let readable = match kind {
        FileKind::Model => version == FORMAT_VERSION,
        FileKind::Truth => (OLDEST_TRUTH_VERSION..=FORMAT_VERSION).contains(&version),
    };
    if !readable {
        return Err(FormatError::UnsupportedVersion {
            path: path.to_path_buf(),
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    if bytes.len() < FIXED_HEADER {
        return Err(truncated(FIXED_HEADER as u64));
    }
    let header_len = le_u32(&bytes[12..16]) as u64;
    let payload_len = le_u64(&bytes[16..24]);
    let stored_crc = le_u32(&bytes[24..28]);
    if header_len < FIXED_HEADER as u64 + 10 {
        return Err(FormatError::CorruptHeader {
            path: path.to_path_buf(),
            problem: format!("header length {header_len} is too small"),
        });
    }
    let total = header_len.checked_add(payload_len).ok_or_else(|| FormatError::CorruptHeader {
        path: path.to_path_buf(),
        problem: "payload length overflows".to_string(),
    })?;
    if actual < total {
        return Err(truncated(total));
    }
    if actual > total {
        return Err(FormatError::CorruptHeader {
            path: path.to_path_buf(),
            problem: format!("{} unexpected bytes after the payload", actual - total),
        });
    }
    let header_len = header_len as usize;
    let header = &bytes[..header_len];
    let header_crc = le_u32(&header[header_len - 4..]);
    let computed_header_crc = crc32fast::hash(&header[..header_len - 4]);
    if header_crc != computed_header_crc {
        return Err(FormatError::CorruptHeader {
            path: path.to_path_buf(),
            problem: format!("header checksum {computed_header_crc:08x} does not match the stored {header_crc:08x}"),
        });
    }

    let mut r = HeaderReader { bytes: &header[..header_len - 4], pos: FIXED_HEADER, path };
    let producer = r.string("producer")?;
    let count = r.u32("section count")?;
    let mut sections: Vec<SectionInfo> = Vec::new();
    for i in 0..count {
        let name = r.string(&format!("name of section {i}"))?;
        let offset = r.u64(&format!("offset of section \"{name}\""))?;
        let length = r.u64(&format!("length of section \"{name}\""))?;
        let in_range = offset.checked_add(length).is_some_and(|end| end <= payload_len);
        if !in_range || sections.iter().any(|s| s.name == name) {
            return Err(FormatError::CorruptHeader {
                path: path.to_path_buf(),
                problem: if in_range {
                    format!("section \"{name}\" is listed twice")
                } else {
                    format!("section \"{name}\" lies outside the payload")
                },
            });
        }
        sections.push(SectionInfo { name, offset, length });
    }
    let payload = &bytes[header_len..];
    let computed = crc32fast::hash(payload);
    if computed != stored_crc {
        return Err(FormatError::ChecksumMismatch { path: path.to_path_buf(), stored: stored_crc, computed });
    }
    Ok(Container {
        path,
        summary: FileSummary {
            kind,
            format_version: version,
            producer,
            sections,
            header_bytes: header_len as u64,
            payload_bytes: payload_len,
            file_bytes: actual,
            checksum: stored_crc,
        },
        payload,
    })
}

fn read_file(path: &Path) -> Result<Vec<u8>, FormatError> {
    std::fs::read(path).map_err(|e| FormatError::io(path, e))
}

// ---------------------------------------------------------------------------
// Models
// ---------------------------------------------------------------------------

/// Section names of a model file, in file order. The first three are required.
pub const MODEL_SECTIONS: [&str; 9] =
    ["meta", "mesh", "shape", "expression", "texture", "age", "prt", "details", "detail_contrast"];

/// Encodes a model into the bytes of a model file (what [`save_model`] writes).
pub fn model_to_bytes(model: &Model) -> Result<Vec<u8>, FormatError> {
    let sections = model_sections(model)?;
    let len: usize = sections.iter().map(|(_, b)| b.len()).sum::<usize>() + 512;
    let mut out = Vec::with_capacity(len);
    write_container(&mut out, FileKind::Model, &sections)
        .map_err(|e| FormatError::Encode { section: "header".into(), message: e.to_string() })?;
    Ok(out)
}

fn model_sections(model: &Model) -> Result<Vec<(String, Vec<u8>)>, FormatError> {
    let mut sections = vec![
        encode_section("meta", &model.meta)?,
        encode_section("mesh", &model.mesh)?,
        encode_section("shape", &model.shape)?,
    ];
    if let Some(e) = &model.expression {
        sections.push(encode_section("expression", e)?);
    }
    if let Some(t) = &model.texture {
        sections.push(encode_section("texture", t)?);
    }
    if let Some(a) = &model.age {
        sections.push(encode_section("age", a)?);
    }
    if let Some(p) = &model.prt {
        sections.push(encode_section("prt", p)?);
    }
    if let Some(d) = &model.details {
        sections.push(encode_section("details", d)?);
    }
    if let Some(c) = &model.detail_contrast {
        sections.push(encode_section("detail_contrast", c)?);
    }
    Ok(sections)
}

/// Saves `model` to `path` atomically (see [`write_atomically`]).
pub fn save_model(model: &Model, path: &Path) -> Result<(), FormatError> {
    let sections = model_sections(model)?;
    write_atomically(path, |w| write_container(w, FileKind::Model, &sections))
}

/// Loads and verifies the model file at `path`.
pub fn load_model(path: &Path) -> Result<Model, FormatError> {
    let bytes = read_file(path)?;
    load_model_from_bytes(&bytes, path)
}

/// Decodes a model file already in memory; `path_for_messages` only names it in errors.
pub fn load_model_from_bytes(bytes: &[u8], path_for_messages: &Path) -> Result<Model, FormatError> {
    let c = parse(bytes, path_for_messages, Some(FileKind::Model))?;
    Ok(Model {
        meta: c.require("meta")?,
        mesh: c.require("mesh")?,
        shape: c.require("shape")?,
        expression: c.decode("expression")?,
        texture: c.decode("texture")?,
        age: c.decode("age")?,
        prt: c.decode("prt")?,
        details: c.decode("details")?,
        detail_contrast: c.decode("detail_contrast")?,
    })
}

// ---------------------------------------------------------------------------
// Truth files
// ---------------------------------------------------------------------------

/// Saves phantom ground truth atomically (container kind [`FileKind::Truth`], one section "truth").
pub fn save_truth(truth: &PhantomTruth, path: &Path) -> Result<(), FormatError> {
    let sections = vec![encode_section("truth", truth)?];
    write_atomically(path, |w| write_container(w, FileKind::Truth, &sections))
}

/// Loads and verifies a phantom truth file.
pub fn load_truth(path: &Path) -> Result<PhantomTruth, FormatError> {
    let bytes = read_file(path)?;
    let c = parse(&bytes, path, Some(FileKind::Truth))?;
    c.require("truth")
}

/// Reads the header of any faceage container file and verifies its checksum, for
/// the `inspect` command; section contents are not decoded.
pub fn inspect(path: &Path) -> Result<FileSummary, FormatError> {
    inspect_bytes(&read_file(path)?, path)
}

/// [`inspect`] of a file already in memory; `path_for_messages` only names it in errors.
pub fn inspect_bytes(bytes: &[u8], path_for_messages: &Path) -> Result<FileSummary, FormatError> {
    Ok(parse(bytes, path_for_messages, None)?.summary)
}
