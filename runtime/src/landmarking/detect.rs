//! Face detection with the `rustface` crate (SeetaFace frontal detector, BSD-2).

use super::{FaceBox, GrayImage};
use crate::error::AgeError;

#[cfg(faceage_seeta_embedded)]
static SEETA_MODEL: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/seeta_fd_frontal_v1.0.bin"));
#[cfg(not(faceage_seeta_embedded))]
static SEETA_MODEL: &[u8] = &[];

/// Longest image side the detector works on; larger photos are box-filtered down
/// first (faces in portraits are large, and detection cost grows with the area).
const DETECT_MAX_SIDE: u32 = 480;

fn model() -> Result<rustface::Model, AgeError> {
    if let Some(path) = std::env::var_os("FACEAGE_FACE_MODEL") {
        return rustface::load_model(&path.to_string_lossy())
            .map_err(|e| AgeError::Invalid(format!("{}: cannot read the face model: {e}", path.to_string_lossy())));
    }
    if SEETA_MODEL.is_empty() {
        return Err(AgeError::Invalid(
            "no face detection model built in; set FACEAGE_FACE_MODEL to rustface's seeta_fd_frontal_v1.0.bin".into(),
        ));
    }
    rustface::read_model(SEETA_MODEL).map_err(|e| AgeError::Invalid(format!("built-in face model: {e}")))
}

/// Detects faces in an 8-bit grey image; boxes in the image's pixel coordinates, most
/// confident first. Boxes are SeetaFace's; [`FaceBox::dlib_like`] converts them to the
/// framing dlib's shape predictor was trained with.
pub fn detect_faces_gray(gray: &GrayImage) -> Result<Vec<FaceBox>, AgeError> {
    let factor = (gray.width.max(gray.height) as f32 / DETECT_MAX_SIDE as f32).ceil().max(1.0) as u32;
    let small = gray.downsampled(factor);
    let bytes: Vec<u8> = small.pixels.iter().map(|&v| v.clamp(0.0, 255.0) as u8).collect();
    let mut detector = rustface::create_detector_with_model(model()?);
    detector.set_min_face_size(24.max(small.width.min(small.height) / 10));
    detector.set_score_thresh(2.0);
    detector.set_pyramid_scale_factor(0.8);
    detector.set_slide_window_step(4, 4);
    let image = rustface::ImageData::new(&bytes, small.width, small.height);
    let f = factor as f32;
    let mut faces: Vec<FaceBox> = detector
        .detect(&image)
        .into_iter()
        .map(|info| {
            let b = info.bbox();
            FaceBox {
                left: b.x() as f32 * f,
                top: b.y() as f32 * f,
                width: b.width() as f32 * f,
                height: b.height() as f32 * f,
                score: info.score() as f32,
            }
        })
        .collect();
    faces.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(faces)
}
