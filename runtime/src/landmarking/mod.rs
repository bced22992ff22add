//! Automatic 68-point landmarks for photos that come without a landmark file:
//! face detection ([`detect`], rustface's SeetaFace model) then dlib's 68-point shape
//! predictor ([`shape_predictor`], read from dlib's `.dat` and run in pure Rust).
//!
//! dlib's 68-point model was trained on iBUG 300-W, whose licence excludes commercial
//! use; the model file is not part of faceage (Debian package `libdlib-data`).

pub mod detect;
pub mod shape_predictor;

use faceage_formats::image::{linear_to_srgb, LinearImage};

use crate::error::AgeError;
pub use detect::detect_faces_gray;
pub use shape_predictor::{ShapePredictor, DEFAULT_MODEL_PATH};

/// An 8-bit grey image stored as f32 values 0–255 (dlib's intensity of an RGB pixel:
/// the integer mean of its three 8-bit sRGB values).
#[derive(Clone, Debug, PartialEq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<f32>,
}

impl GrayImage {
    /// dlib's grey value of each pixel of a linear-RGB image (re-encoded to 8-bit sRGB).
    pub fn from_linear(image: &LinearImage) -> GrayImage {
        let byte = |v: f32| (linear_to_srgb(v).clamp(0.0, 1.0) * 255.0).round() as u32;
        let pixels = image.pixels.iter().map(|p| ((byte(p[0]) + byte(p[1]) + byte(p[2])) / 3) as f32).collect();
        GrayImage { width: image.width, height: image.height, pixels }
    }

    /// Box-filters by an integer `factor` (1 = copy); partial edge blocks are averaged too.
    pub fn downsampled(&self, factor: u32) -> GrayImage {
        if factor <= 1 {
            return self.clone();
        }
        let (w, h) = (self.width.div_ceil(factor), self.height.div_ceil(factor));
        let mut pixels = vec![0.0f32; (w * h) as usize];
        for (y, row) in pixels.chunks_exact_mut(w as usize).enumerate() {
            for (x, out) in row.iter_mut().enumerate() {
                let (mut sum, mut n) = (0.0f32, 0.0f32);
                for yy in (y as u32 * factor)..((y as u32 + 1) * factor).min(self.height) {
                    let base = (yy * self.width) as usize;
                    for xx in (x as u32 * factor)..((x as u32 + 1) * factor).min(self.width) {
                        sum += self.pixels[base + xx as usize];
                        n += 1.0;
                    }
                }
                *out = sum / n;
            }
        }
        GrayImage { width: w, height: h, pixels }
    }
}

/// A face box in pixels: dlib's `rectangle(left, top, right, bottom)` with inclusive
/// `right = left + width - 1`, `bottom = top + height - 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceBox {
    pub left: f32,
    pub top: f32,
    pub width: f32,
    pub height: f32,
    /// Detector confidence (larger is more confident); 0 for boxes made by hand.
    pub score: f32,
}

impl FaceBox {
    /// dlib's inclusive right edge.
    pub fn right(&self) -> f32 {
        self.left + self.width - 1.0
    }

    /// dlib's inclusive bottom edge.
    pub fn bottom(&self) -> f32 {
        self.top + self.height - 1.0
    }

    /// Area in square pixels.
    pub fn area(&self) -> f32 {
        self.width * self.height
    }

    /// Rounds the corners to whole pixels, as dlib's integer rectangles have them.
    pub fn rounded(&self) -> FaceBox {
        let (l, t) = (self.left.round(), self.top.round());
        FaceBox {
            left: l,
            top: t,
            width: (self.left + self.width).round() - l,
            height: (self.top + self.height).round() - t,
            score: self.score,
        }
    }

    /// Maps a SeetaFace (rustface) box to the framing of dlib's HOG detector, which dlib's
    /// shape predictor was trained with: `DLIB_FROM_SEETA` = (centre x shift, centre y
    /// shift, size scale), in units of the box size.
    pub fn dlib_like(&self) -> FaceBox {
        let [dx, dy, s] = DLIB_FROM_SEETA;
        let (cx, cy) = (self.left + self.width * (0.5 + dx), self.top + self.height * (0.5 + dy));
        let size = 0.5 * (self.width + self.height) * s;
        FaceBox { left: cx - size / 2.0, top: cy - size / 2.0, width: size, height: size, score: self.score }.rounded()
    }
}

/// SeetaFace box → dlib box (centre shift x, y and scale, in box sizes); measured on
/// FG-NET by scripts/check_landmarks_vs_dlib.py (dlib's detector vs rustface's).
/// Medians over 790 FG-NET faces: x shift −0.005 (taken as 0), y +0.062, scale 0.918.
pub const DLIB_FROM_SEETA: [f32; 3] = [0.0, 0.062, 0.918];

/// Detects the faces in a photo, most confident first.
pub fn detect_faces(image: &LinearImage) -> Vec<FaceBox> {
    detect_faces_gray(&GrayImage::from_linear(image)).unwrap_or_default()
}

/// Landmarks of the largest face in `image`, in iBUG order: detection, then the shape
/// predictor on the detector's box mapped to dlib's framing.
pub fn auto_landmarks(image: &LinearImage, predictor: &ShapePredictor) -> Result<Vec<[f32; 2]>, AgeError> {
    let gray = GrayImage::from_linear(image);
    auto_landmarks_gray(&gray, predictor)
}

/// [`auto_landmarks`] on an already converted grey image.
pub fn auto_landmarks_gray(gray: &GrayImage, predictor: &ShapePredictor) -> Result<Vec<[f32; 2]>, AgeError> {
    let faces = detect_faces_gray(gray)?;
    let Some(face) = faces.iter().max_by(|a, b| a.area().total_cmp(&b.area())) else {
        return Err(AgeError::Invalid(format!(
            "no face found in the {}×{} photo (give a landmark file instead)",
            gray.width, gray.height
        )));
    };
    Ok(predictor.predict_parts(gray, &face.dlib_like()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blank_photo_has_no_face() {
        let blank = LinearImage::filled(320, 240, [0.2, 0.2, 0.2]);
        assert!(detect_faces(&blank).is_empty());
        let model = std::path::Path::new(DEFAULT_MODEL_PATH);
        if !model.exists() {
            eprintln!("skipping the no-face error check: {DEFAULT_MODEL_PATH} missing");
            return;
        }
        let predictor = ShapePredictor::load(model).unwrap();
        match auto_landmarks(&blank, &predictor) {
            Err(AgeError::Invalid(m)) => assert!(m.contains("no face found") && m.contains("320×240"), "{m}"),
            other => panic!("expected a no-face error, got {other:?}"),
        }
    }

    #[test]
    fn grey_is_dlibs_integer_mean() {
        let srgb = |v: f32| faceage_formats::image::srgb_to_linear(v / 255.0);
        let img =
            LinearImage { width: 2, height: 1, pixels: vec![[srgb(10.0), srgb(20.0), srgb(31.0)], [srgb(255.0); 3]] };
        assert_eq!(GrayImage::from_linear(&img).pixels, vec![20.0, 255.0]);
        let box_ = FaceBox { left: 10.0, top: 20.0, width: 100.0, height: 100.0, score: 1.0 };
        assert_eq!((box_.right(), box_.bottom()), (109.0, 119.0));
        let framed = box_.dlib_like();
        assert!((framed.width - 92.0).abs() <= 1.0 && framed.top > box_.top, "{framed:?}");
    }

    /// On real photos the automatic landmarks land near the manual FG-NET ones.
    #[test]
    fn fgnet_auto_landmarks_are_close_to_the_manual_ones() {
        let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/fgnet");
        let model = std::path::Path::new(DEFAULT_MODEL_PATH);
        if !data.is_dir() || !model.exists() {
            eprintln!("skipping: FG-NET or {DEFAULT_MODEL_PATH} missing");
            return;
        }
        let predictor = ShapePredictor::load(model).unwrap();
        let mut errors = Vec::new();
        for name in ["001A02", "008A35", "016A16", "025A03", "033A30", "041A04", "049A06", "058A17", "068A00"] {
            let Ok(image) = crate::read_photo(&data.join(format!("images/{name}.JPG"))) else { continue };
            let pts = data.join(format!("points/{}.pts", name.replacen('A', "a", 1)));
            let truth = faceage_formats::landmarks::read_fgnet_pts(&pts, None).unwrap();
            let auto = auto_landmarks(&image, &predictor).unwrap();
            let d = |a: [f32; 2], b: [f32; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            let iod = d(truth[36], truth[45]);
            errors.push((17..68).map(|i| d(auto[i], truth[i])).sum::<f32>() / 51.0 / iod);
        }
        assert!(errors.len() >= 8, "only {} FG-NET photos read", errors.len());
        let mean = errors.iter().sum::<f32>() / errors.len() as f32;
        assert!(mean < 0.08, "NME {mean} (per photo {errors:?})");
    }
}
