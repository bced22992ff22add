//! dlib's 68-point shape predictor (Kazemi & Sullivan's cascade of regression trees),
//! read from dlib's own serialised `.dat` file and evaluated in pure Rust with dlib's
//! exact feature lookup (nearest pixel, 0 outside the image, similarity transform
//! from the mean shape to the current shape).

use std::path::Path;

use super::{FaceBox, GrayImage, GreyPixels};
use crate::error::AgeError;

/// Debian's `libdlib-data` puts the 68-point model here.
pub const DEFAULT_MODEL_PATH: &str = "/usr/share/dlib/shape_predictor_68_face_landmarks.dat";

#[derive(Clone, Debug)]
struct Split {
    idx1: u32,
    idx2: u32,
    thresh: f32,
}

#[derive(Clone, Debug)]
struct Tree {
    splits: Vec<Split>,
    /// `leaves.len() == (splits.len() + 1) * 2 * parts`.
    leaves: Vec<f32>,
}

#[derive(Clone, Debug)]
struct Level {
    trees: Vec<Tree>,
    anchor: Vec<u32>,
    deltas: Vec<[f32; 2]>,
}

/// A loaded dlib shape predictor.
#[derive(Clone, Debug)]
pub struct ShapePredictor {
    /// Mean shape in face-box coordinates (0..1), interleaved x, y.
    initial: Vec<f32>,
    levels: Vec<Level>,
}

/// Reader of dlib's serialisation (dlib/serialize.h): integers as a control byte
/// (bit 7 sign, low 4 bits byte count) followed by little-endian bytes; floats as a
/// (mantissa int64, exponent int16) pair of such integers, or in dlib's older ASCII form.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn fail(&self, what: &str) -> String {
        format!("{what} at byte {}", self.pos)
    }

    fn int(&mut self) -> Result<i64, String> {
        let control = *self.bytes.get(self.pos).ok_or_else(|| self.fail("file ends inside an integer"))?;
        let size = (control & 0x0f) as usize;
        if size > 8 || control & 0x70 != 0 {
            return Err(self.fail(&format!("bad integer control byte 0x{control:02x}")));
        }
        let body = self
            .bytes
            .get(self.pos + 1..self.pos + 1 + size)
            .ok_or_else(|| self.fail("file ends inside an integer"))?;
        let mut v: u64 = 0;
        for (i, &b) in body.iter().enumerate() {
            v |= (b as u64) << (8 * i);
        }
        self.pos += 1 + size;
        Ok(if control & 0x80 != 0 { (v as i64).wrapping_neg() } else { v as i64 })
    }

    fn count(&mut self, what: &str) -> Result<usize, String> {
        let v = self.int()?;
        usize::try_from(v).ok().filter(|&n| n < 1 << 28).ok_or_else(|| self.fail(&format!("bad {what} count {v}")))
    }

    fn float(&mut self) -> Result<f32, String> {
        let first = *self.bytes.get(self.pos).ok_or_else(|| self.fail("file ends inside a float"))?;
        if first & 0x70 == 0 {
            let mantissa = self.int()?;
            let exponent = self.int()?;
            return Ok(match exponent {
                32000 => f32::INFINITY,
                32001 => f32::NEG_INFINITY,
                32002 => f32::NAN,
                e => (mantissa as f64 * 2f64.powi(e as i32)) as f32,
            });
        }
        // Old format: ASCII number followed by one space.
        let start = self.pos;
        let end = self.bytes[start..]
            .iter()
            .position(|&b| b == b' ')
            .map(|n| start + n)
            .ok_or_else(|| self.fail("unterminated ASCII float"))?;
        let text = std::str::from_utf8(&self.bytes[start..end]).map_err(|_| self.fail("bad ASCII float"))?;
        self.pos = end + 1;
        match text {
            "inf" => Ok(f32::INFINITY),
            "ninf" => Ok(f32::NEG_INFINITY),
            "nan" => Ok(f32::NAN),
            t => t.parse::<f32>().map_err(|_| self.fail(&format!("bad ASCII float \"{t}\""))),
        }
    }

    /// dlib `matrix<float,0,1>`: rows and columns (negated in the current format), then the values.
    fn column(&mut self) -> Result<Vec<f32>, String> {
        let rows = self.int()?.unsigned_abs() as usize;
        let cols = self.int()?.unsigned_abs() as usize;
        if cols != 1 || rows > 1 << 20 {
            return Err(self.fail(&format!("expected a column vector, found {rows}×{cols}")));
        }
        (0..rows).map(|_| self.float()).collect()
    }
}

impl ShapePredictor {
    /// Loads a dlib `shape_predictor` `.dat` file (e.g. [`DEFAULT_MODEL_PATH`]).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, AgeError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| {
            AgeError::Invalid(format!(
                "{}: cannot read the dlib shape predictor: {e} (Debian package libdlib-data installs it)",
                path.display()
            ))
        })?;
        Self::from_bytes(&bytes)
            .map_err(|m| AgeError::Invalid(format!("{}: not a dlib shape predictor: {m}", path.display())))
    }

    /// Parses the bytes of a dlib `shape_predictor` file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        let mut r = Reader { bytes, pos: 0 };
        let version = r.int()?;
        if version != 1 {
            return Err(format!("unsupported shape_predictor version {version}"));
        }
        let initial = r.column()?;
        let parts2 = initial.len();
        if parts2 == 0 || parts2 % 2 != 0 {
            return Err(format!("initial shape has {parts2} values"));
        }
        let n_levels = r.count("cascade level")?;
        let mut forests = Vec::with_capacity(n_levels);
        for _ in 0..n_levels {
            let n_trees = r.count("tree")?;
            let mut trees = Vec::with_capacity(n_trees);
            for _ in 0..n_trees {
                let n_splits = r.count("split")?;
                let mut splits = Vec::with_capacity(n_splits);
                for _ in 0..n_splits {
                    let idx1 = r.count("feature index")? as u32;
                    let idx2 = r.count("feature index")? as u32;
                    splits.push(Split { idx1, idx2, thresh: r.float()? });
                }
                let n_leaves = r.count("leaf")?;
                if n_leaves != n_splits + 1 {
                    return Err(r.fail(&format!("tree with {n_splits} splits has {n_leaves} leaves")));
                }
                let mut leaves = Vec::with_capacity(n_leaves * parts2);
                for _ in 0..n_leaves {
                    let leaf = r.column()?;
                    if leaf.len() != parts2 {
                        return Err(r.fail(&format!("leaf has {} values, shape has {parts2}", leaf.len())));
                    }
                    leaves.extend(leaf);
                }
                trees.push(Tree { splits, leaves });
            }
            forests.push(trees);
        }
        let n = r.count("anchor level")?;
        if n != n_levels {
            return Err(r.fail(&format!("{n} anchor sets for {n_levels} levels")));
        }
        let mut anchors = Vec::with_capacity(n);
        for _ in 0..n {
            let k = r.count("anchor")?;
            let a: Result<Vec<u32>, String> = (0..k)
                .map(|_| {
                    let i = r.count("anchor index")?;
                    if i * 2 >= parts2 {
                        return Err(r.fail(&format!("anchor {i} beyond the {} parts", parts2 / 2)));
                    }
                    Ok(i as u32)
                })
                .collect();
            anchors.push(a?);
        }
        let n = r.count("delta level")?;
        if n != n_levels {
            return Err(r.fail(&format!("{n} delta sets for {n_levels} levels")));
        }
        let mut levels = Vec::with_capacity(n_levels);
        for (trees, anchor) in forests.into_iter().zip(anchors) {
            let k = r.count("delta")?;
            if k != anchor.len() {
                return Err(r.fail(&format!("{k} deltas for {} anchors", anchor.len())));
            }
            let deltas: Result<Vec<[f32; 2]>, String> = (0..k).map(|_| Ok([r.float()?, r.float()?])).collect();
            let deltas = deltas?;
            for t in &trees {
                if t.splits.iter().any(|s| s.idx1 as usize >= k || s.idx2 as usize >= k) {
                    return Err(format!("a split uses a feature beyond the {k} pixels of its level"));
                }
            }
            levels.push(Level { trees, anchor, deltas });
        }
        if r.pos != bytes.len() {
            return Err(r.fail("trailing data"));
        }
        Ok(ShapePredictor { initial, levels })
    }

    /// Number of landmarks the model predicts (68 for iBUG's markup).
    pub fn num_parts(&self) -> usize {
        self.initial.len() / 2
    }

    /// Predicts the landmarks inside `face` (pixel coordinates, iBUG order).
    /// Points beyond the model's parts (models with fewer than 68) are NaN.
    pub fn predict(&self, image: &GrayImage, face: &FaceBox) -> [[f32; 2]; 68] {
        let points = self.predict_parts(image, face);
        std::array::from_fn(|i| points.get(i).copied().unwrap_or([f32::NAN, f32::NAN]))
    }

    /// The face box in which the model's mean shape best matches `points` (least squares
    /// over a shift and one scale, as dlib's square detector boxes have): the framing
    /// dlib's training boxes had for a face whose landmarks are `points`, because the mean
    /// shape is the training shapes' mean in box coordinates.
    pub fn box_for(&self, points: &[[f32; 2]]) -> FaceBox {
        let n = points.len().min(self.num_parts()).max(1) as f64;
        let pairs = || self.initial.chunks_exact(2).zip(points).map(|(u, p)| ([u[0] as f64, u[1] as f64], p));
        let (mut mu, mut mp) = ([0.0f64; 2], [0.0f64; 2]);
        for (u, p) in pairs() {
            for k in 0..2 {
                mu[k] += u[k] / n;
                mp[k] += p[k] as f64 / n;
            }
        }
        let (mut cross, mut norm) = (0.0f64, 0.0f64);
        for (u, p) in pairs() {
            for k in 0..2 {
                cross += (u[k] - mu[k]) * (p[k] as f64 - mp[k]);
                norm += (u[k] - mu[k]).powi(2);
            }
        }
        // `predict_parts` maps box coordinate 1 to `right`, i.e. `left + width - 1`.
        let side = if norm > 0.0 { cross / norm } else { 0.0 };
        let (left, top) = (mp[0] - side * mu[0], mp[1] - side * mu[1]);
        FaceBox { left: left as f32, top: top as f32, width: side as f32 + 1.0, height: side as f32 + 1.0, score: 0.0 }
            .rounded()
    }

    /// Predicts all parts of the model (any count).
    pub fn predict_parts(&self, image: &impl GreyPixels, face: &FaceBox) -> Vec<[f32; 2]> {
        let mut shape = self.initial.clone();
        let mut features = Vec::new();
        let (left, top) = (face.left as f64, face.top as f64);
        let (sx, sy) = ((face.right() - face.left) as f64, (face.bottom() - face.top) as f64);
        let [w, h] = image.size().map(i64::from);
        for level in &self.levels {
            let m = similarity(&self.initial, &shape);
            features.clear();
            features.extend(level.anchor.iter().zip(&level.deltas).map(|(&a, d)| {
                // In f32 as dlib (float matrix times float vector), then to pixels in f64.
                let u = m[0] * d[0] + m[1] * d[1] + shape[2 * a as usize];
                let v = m[2] * d[0] + m[3] * d[1] + shape[2 * a as usize + 1];
                let px = (left + sx * u as f64 + 0.5).floor() as i64;
                let py = (top + sy * v as f64 + 0.5).floor() as i64;
                if px >= 0 && py >= 0 && px < w && py < h {
                    image.at(px as u32, py as u32)
                } else {
                    0.0
                }
            }));
            for tree in &level.trees {
                let mut i = 0usize;
                while i < tree.splits.len() {
                    let s = &tree.splits[i];
                    i = if features[s.idx1 as usize] - features[s.idx2 as usize] > s.thresh {
                        2 * i + 1
                    } else {
                        2 * i + 2
                    };
                }
                let leaf = &tree.leaves[(i - tree.splits.len()) * shape.len()..][..shape.len()];
                for (s, l) in shape.iter_mut().zip(leaf) {
                    *s += l;
                }
            }
        }
        shape.chunks_exact(2).map(|p| [(left + sx * p[0] as f64) as f32, (top + sy * p[1] as f64) as f32]).collect()
    }
}

/// The 2×2 part (row-major) of the least-squares similarity transform taking `from`
/// to `to` (Umeyama; closed form in 2-D), computed in f64 and rounded to f32 as dlib does.
fn similarity(from: &[f32], to: &[f32]) -> [f32; 4] {
    let n = (from.len() / 2) as f64;
    let mean = |s: &[f32]| {
        let (mut x, mut y) = (0.0f64, 0.0f64);
        for p in s.chunks_exact(2) {
            x += p[0] as f64;
            y += p[1] as f64;
        }
        (x / n, y / n)
    };
    let (fx, fy) = mean(from);
    let (tx, ty) = mean(to);
    let (mut a, mut b, mut norm) = (0.0f64, 0.0f64, 0.0f64);
    for (f, t) in from.chunks_exact(2).zip(to.chunks_exact(2)) {
        let (ux, uy) = (f[0] as f64 - fx, f[1] as f64 - fy);
        let (vx, vy) = (t[0] as f64 - tx, t[1] as f64 - ty);
        a += ux * vx + uy * vy;
        b += ux * vy - uy * vx;
        norm += ux * ux + uy * uy;
    }
    if norm <= 0.0 {
        return [1.0, 0.0, 0.0, 1.0];
    }
    let (a, b) = (a / norm, b / norm);
    [a as f32, -b as f32, b as f32, a as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ser_int(out: &mut Vec<u8>, v: i64) {
        let mag = v.unsigned_abs();
        let bytes: Vec<u8> = mag.to_le_bytes().into_iter().rev().skip_while(|&b| b == 0).collect();
        let body: Vec<u8> = bytes.into_iter().rev().collect();
        out.push(body.len() as u8 | if v < 0 { 0x80 } else { 0 });
        out.extend(body);
    }

    #[test]
    fn reads_compact_integers_and_floats() {
        let mut b = Vec::new();
        for v in [0i64, 1, -1, 300, -70000, i64::MAX] {
            ser_int(&mut b, v);
        }
        // 0.75 = 3 · 2^-2, -5 = -5 · 2^0
        ser_int(&mut b, 3);
        ser_int(&mut b, -2);
        ser_int(&mut b, -5);
        ser_int(&mut b, 0);
        b.extend(b"1.5 ");
        let mut r = Reader { bytes: &b, pos: 0 };
        for v in [0i64, 1, -1, 300, -70000, i64::MAX] {
            assert_eq!(r.int().unwrap(), v);
        }
        assert_eq!(r.float().unwrap(), 0.75);
        assert_eq!(r.float().unwrap(), -5.0);
        assert_eq!(r.float().unwrap(), 1.5);
        assert!(r.int().is_err(), "reading past the end must fail");
    }

    #[test]
    fn similarity_recovers_a_rotation_and_scale() {
        let from = [0.0f32, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let (c, s) = (2.0f32 * 0.3f32.cos(), 2.0f32 * 0.3f32.sin());
        let to: Vec<f32> =
            from.chunks(2).flat_map(|p| [c * p[0] - s * p[1] + 5.0, s * p[0] + c * p[1] - 1.0]).collect();
        let m = similarity(&from, &to);
        for (got, want) in m.iter().zip([c, -s, s, c]) {
            assert!((got - want).abs() < 1e-6, "{m:?}");
        }
    }

    /// A model without trees predicts its mean shape placed in the box, so the box that
    /// `box_for` makes from that prediction must be the box itself.
    #[test]
    fn box_for_inverts_the_placement_of_the_mean_shape() {
        let predictor =
            ShapePredictor { initial: vec![0.1, 0.2, 0.9, 0.25, 0.5, 0.6, 0.3, 0.95, 0.7, 0.9], levels: vec![] };
        let image = GrayImage { width: 400, height: 300, pixels: vec![0.0; 400 * 300] };
        for face in [
            FaceBox { left: 37.0, top: 12.0, width: 180.0, height: 180.0, score: 0.0 },
            FaceBox { left: -20.0, top: 150.0, width: 61.0, height: 61.0, score: 0.0 },
        ] {
            let points = predictor.predict_parts(&image, &face);
            assert_eq!(predictor.box_for(&points), face);
        }
    }

    #[test]
    fn rejects_truncated_models() {
        let mut b = Vec::new();
        ser_int(&mut b, 1);
        ser_int(&mut b, -4);
        ser_int(&mut b, -1);
        let e = ShapePredictor::from_bytes(&b).unwrap_err();
        assert!(e.contains("file ends"), "{e}");
        let mut b = Vec::new();
        ser_int(&mut b, 2);
        assert!(ShapePredictor::from_bytes(&b).unwrap_err().contains("version 2"));
    }
}
