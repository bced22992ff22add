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
/// framing dlib's shape predictor was trained with. The image is searched at a working
/// size of `DETECT_MAX_SIDE`, for faces of at least a tenth of its shorter side there:
/// [`detect_small_faces_gray`] looks for smaller ones.
pub fn detect_faces_gray(gray: &GrayImage) -> Result<Vec<FaceBox>, AgeError> {
    let factor = working_factor(gray);
    detect_at(gray, factor, working_min_face(gray, factor), None)
}

/// Faces smaller than [`detect_faces_gray`] finds in a photo larger than its working size
/// (a face in a group photo or a wide shot: 041A21's face, 200 px across, in a 6048×4032
/// photo is 15 px at that size). The photo is searched again at three times the working
/// size for faces smaller than the last search looked for, then three times that, down
/// to `SMALLEST_FACE_PX` of the photo's pixels; the first search that finds a face
/// returns what it found, most confident first. Empty when the photo is no larger than
/// the working size.
pub fn detect_small_faces_gray(gray: &GrayImage) -> Result<Vec<FaceBox>, AgeError> {
    for (factor, min_face, max_face) in small_face_searches(gray) {
        let faces = detect_at(gray, factor, min_face, Some(max_face))?;
        if !faces.is_empty() {
            return Ok(faces);
        }
    }
    Ok(Vec::new())
}

/// The smallest face (pixels across, in the photo) [`detect_faces_gray`] and
/// [`detect_small_faces_gray`] look for in `gray`.
pub fn smallest_face_px(gray: &GrayImage) -> u32 {
    let factor = working_factor(gray);
    small_face_searches(gray).last().map_or(working_min_face(gray, factor) * factor, |&(f, min, _)| min * f)
}

/// [`detect_small_faces_gray`]'s searches: reduction factor, smallest and largest face
/// (pixels across at that reduction).
fn small_face_searches(gray: &GrayImage) -> Vec<(u32, u32, u32)> {
    let mut factor = working_factor(gray);
    // Photo pixels of the smallest face the last search looked for.
    let mut smallest = working_min_face(gray, factor) * factor;
    let mut searches = Vec::new();
    while factor > 1 && smallest > SMALLEST_FACE_PX {
        let finer = factor.div_ceil(FINER_SEARCH_STEP);
        let min_face = MIN_FACE_PX.max(SMALLEST_FACE_PX.div_ceil(finer));
        // The searches overlap by a factor of two in face size.
        let max_face = (2 * smallest).div_ceil(finer).max(min_face);
        searches.push((finer, min_face, max_face));
        (factor, smallest) = (finer, min_face * finer);
    }
    searches
}

/// The smallest face (pixels across at the working size) [`detect_faces_gray`] looks for:
/// a tenth of the shorter side there.
fn working_min_face(gray: &GrayImage, factor: u32) -> u32 {
    MIN_FACE_PX.max(gray.width.min(gray.height).div_ceil(factor) / 10)
}

/// Smallest face (pixels across, at the working size) the detector is asked to find.
const MIN_FACE_PX: u32 = 24;

/// Smallest face (pixels across, in the photo) [`detect_small_faces_gray`] looks for: a
/// third of FG-NET's smallest faces (about 150 px across); a smaller face shows too
/// little to age.
const SMALLEST_FACE_PX: u32 = 48;

/// Each search of [`detect_small_faces_gray`] works at this many times the last one's size.
const FINER_SEARCH_STEP: u32 = 3;

/// The integer reduction that brings the image's longest side to at most `DETECT_MAX_SIDE`.
fn working_factor(gray: &GrayImage) -> u32 {
    (gray.width.max(gray.height) as f32 / DETECT_MAX_SIDE as f32).ceil().max(1.0) as u32
}

/// Faces from `min_face` to `max_face` pixels across (None: any size) in `gray` reduced by
/// `factor`, in `gray`'s pixels, most confident first.
fn detect_at(gray: &GrayImage, factor: u32, min_face: u32, max_face: Option<u32>) -> Result<Vec<FaceBox>, AgeError> {
    let small = gray.downsampled(factor);
    let bytes: Vec<u8> = small.pixels.iter().map(|&v| v.clamp(0.0, 255.0) as u8).collect();
    let mut detector = rustface::create_detector_with_model(model()?);
    detector.set_min_face_size(min_face);
    if let Some(max_face) = max_face {
        detector.set_max_face_size(max_face);
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The searches reach down to `SMALLEST_FACE_PX` without a gap in face size.
    #[test]
    fn the_finer_searches_cover_every_face_size_down_to_the_smallest() {
        for (w, h) in [(6048u32, 4032u32), (4000, 6000), (1000, 800), (481, 300), (12000, 9000)] {
            let gray = GrayImage { width: w, height: h, pixels: Vec::new() };
            let factor = working_factor(&gray);
            let mut smallest = working_min_face(&gray, factor) * factor;
            let searches = small_face_searches(&gray);
            for &(f, min, max) in &searches {
                assert!(f < factor && min >= MIN_FACE_PX && max >= min, "{w}×{h}: {searches:?}");
                assert!(max * f >= smallest, "{w}×{h}: a gap below {smallest} px: {searches:?}");
                smallest = min * f;
            }
            assert!(smallest <= SMALLEST_FACE_PX.max(MIN_FACE_PX), "{w}×{h}: down to {smallest} px only");
            assert_eq!(smallest_face_px(&gray), smallest);
        }
        let large = GrayImage { width: 6048, height: 4032, pixels: Vec::new() };
        assert_eq!(small_face_searches(&large).len(), 2, "a 24-MP photo is searched at 1/5 and 1/2 of its size");
        let small = GrayImage { width: 378, height: 496, pixels: Vec::new() };
        assert!(small_face_searches(&small).is_empty(), "FG-NET's photos are searched once");
    }
}
