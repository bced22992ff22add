//! Checkpoints of the MoMo-PRT bake: one file per finished training shape, written
//! atomically, so an interrupted bake resumes without redoing finished shapes. A file
//! is used only if its fingerprint (shape, mesh, rays, seed) matches; anything else
//! (stale, foreign, damaged) is re-baked and overwritten.

use super::bake::Transfer;
use crate::error::BuildError;
use crate::phantom::fields::mix64;
use faceage_formats::container::write_atomically;
use std::io::Write;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"FAPRTCK1";
const HEADER: usize = 8 + 8 + 4;

/// The file of training shape `index`.
pub fn shape_path(dir: &Path, index: usize) -> PathBuf {
    dir.join(format!("shape-{index:05}.prtck"))
}

/// A 64-bit fingerprint of everything a shape's transfer depends on.
pub fn fingerprint(positions: &[[f32; 3]], triangles: &[[u32; 3]], rays: usize, seed: u64) -> u64 {
    let mut h = mix64(rays as u64 ^ mix64(seed));
    for p in positions {
        for v in p {
            h = mix64(h ^ v.to_bits() as u64);
        }
    }
    for t in triangles {
        h = mix64(h ^ ((t[0] as u64) << 32 | t[1] as u64) ^ ((t[2] as u64) << 17));
    }
    h
}

fn checksum(data: &[u8]) -> u64 {
    data.chunks(8).fold(0x243F_6A88_85A3_08D3, |h, c| {
        let mut b = [0u8; 8];
        b[..c.len()].copy_from_slice(c);
        mix64(h ^ u64::from_le_bytes(b))
    })
}

/// Writes one shape's transfer atomically.
pub fn write(path: &Path, fingerprint: u64, transfer: &[Transfer]) -> Result<(), BuildError> {
    let mut body = Vec::with_capacity(transfer.len() * 36);
    for t in transfer {
        for v in t {
            body.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_atomically(path, |w| {
        w.write_all(MAGIC)?;
        w.write_all(&fingerprint.to_le_bytes())?;
        w.write_all(&(transfer.len() as u32).to_le_bytes())?;
        w.write_all(&body)?;
        w.write_all(&checksum(&body).to_le_bytes())
    })?;
    Ok(())
}

/// Reads one shape's transfer if the file exists and matches; `None` means "bake it".
pub fn read(path: &Path, fingerprint: u64, vertex_count: usize) -> Result<Option<Vec<Transfer>>, BuildError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(BuildError::io(path, e)),
    };
    let body_len = vertex_count * 36;
    if bytes.len() != HEADER + body_len + 8 || &bytes[..8] != MAGIC {
        return Ok(None);
    }
    let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().unwrap_or([0; 8]));
    let count = u32::from_le_bytes(bytes[16..20].try_into().unwrap_or([0; 4])) as usize;
    let body = &bytes[HEADER..HEADER + body_len];
    if u64_at(8) != fingerprint || count != vertex_count || u64_at(HEADER + body_len) != checksum(body) {
        return Ok(None);
    }
    let floats: Vec<f32> = body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok(Some(floats.chunks_exact(9).map(|c| std::array::from_fn(|j| c[j])).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_rejects_mismatch_or_damage() {
        let dir = tempfile::tempdir().unwrap();
        let p = shape_path(dir.path(), 3);
        let t: Vec<Transfer> = (0..5).map(|i| std::array::from_fn(|j| (i * 9 + j) as f32 * 0.1)).collect();
        assert!(read(&p, 7, 5).unwrap().is_none());
        write(&p, 7, &t).unwrap();
        assert_eq!(read(&p, 7, 5).unwrap().unwrap(), t);
        assert!(read(&p, 8, 5).unwrap().is_none());
        assert!(read(&p, 7, 6).unwrap().is_none());
        let mut b = std::fs::read(&p).unwrap();
        b[30] ^= 1;
        std::fs::write(&p, b).unwrap();
        assert!(read(&p, 7, 5).unwrap().is_none());
    }
}
