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
use crate::fit::eye_centres;
use crate::pixel_window::PointBox;
pub use detect::{detect_faces_gray, detect_small_faces_gray, smallest_face_px};
pub use shape_predictor::{ShapePredictor, DEFAULT_MODEL_PATH};

/// The share of the pixels at either end of the grey levels that
/// [`GrayImage::stretched_if_dim`] lets go to black or white.
pub const STRETCH_TAIL: f64 = 0.005;

/// Fewer grey levels than this between the darkest and the brightest pixels (less their
/// [`STRETCH_TAIL`]) make a photo dim: FG-NET's 041A21 scaled to 0.3 of its levels (76
/// levels) still shows its face to the detector, scaled to 0.2 (51 levels) it does not.
pub const DIM_PHOTO_LEVELS: usize = 96;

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

    /// The grey levels stretched so that the darkest and the brightest [`STRETCH_TAIL`] of
    /// the pixels span 0–255, if the levels between them span fewer than
    /// [`DIM_PHOTO_LEVELS`] (an underexposed or washed-out photo, in which the detector
    /// finds no face); `None` for a photo with enough contrast.
    pub fn stretched_if_dim(&self) -> Option<GrayImage> {
        let mut histogram = [0usize; 256];
        for &v in &self.pixels {
            histogram[v.round().clamp(0.0, 255.0) as usize] += 1;
        }
        let tail = (self.pixels.len() as f64 * STRETCH_TAIL) as usize;
        let lo = level_past_tail(&histogram, tail, 0..256)?;
        let hi = level_past_tail(&histogram, tail, (0..256).rev())?;
        if hi <= lo || hi - lo >= DIM_PHOTO_LEVELS {
            return None;
        }
        let scale = 255.0 / (hi - lo) as f32;
        let pixels = self.pixels.iter().map(|&v| ((v - lo as f32) * scale).clamp(0.0, 255.0)).collect();
        Some(GrayImage { width: self.width, height: self.height, pixels })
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

/// A turn of an image onto a canvas (all of the image, or a square around a point), with
/// the maps between the canvas's and the original's pixel coordinates.
#[derive(Clone, Copy, Debug)]
struct Turn {
    cos: f64,
    sin: f64,
    /// The original-image point the turn is about, and where it lands on the canvas
    /// (pixel-centre coordinates).
    centre: [f64; 2],
    turned_centre: [f64; 2],
    turned_size: [u32; 2],
}

impl Turn {
    /// A turn by `degrees` clockwise as seen on screen (y points down).
    fn new(width: u32, height: u32, degrees: f64) -> Turn {
        let (sin, cos) = sin_cos(degrees);
        let (w, h) = (width as f64, height as f64);
        let turned_size =
            [(w * cos.abs() + h * sin.abs()).round() as u32, (w * sin.abs() + h * cos.abs()).round() as u32];
        let centre = [(w - 1.0) / 2.0, (h - 1.0) / 2.0];
        let turned_centre = [(turned_size[0] as f64 - 1.0) / 2.0, (turned_size[1] as f64 - 1.0) / 2.0];
        Turn { cos, sin, centre, turned_centre, turned_size }
    }

    /// A turn by `degrees` onto a square canvas of `side` pixels centred on `centre` (an
    /// original-image point): the neighbourhood of a face, without turning the whole photo.
    fn around(centre: [f32; 2], side: u32, degrees: f64) -> Turn {
        let (sin, cos) = sin_cos(degrees);
        let middle = (side as f64 - 1.0) / 2.0;
        Turn {
            cos,
            sin,
            centre: [centre[0] as f64, centre[1] as f64],
            turned_centre: [middle, middle],
            turned_size: [side, side],
        }
    }

    /// An original-image point in the turned canvas's coordinates.
    fn forward(&self, p: [f32; 2]) -> [f32; 2] {
        let (x, y) = (p[0] as f64 - self.centre[0], p[1] as f64 - self.centre[1]);
        [
            (self.turned_centre[0] + self.cos * x - self.sin * y) as f32,
            (self.turned_centre[1] + self.sin * x + self.cos * y) as f32,
        ]
    }

    /// A turned-canvas point in the original image's coordinates.
    fn back(&self, p: [f32; 2]) -> [f32; 2] {
        let (x, y) = (p[0] as f64 - self.turned_centre[0], p[1] as f64 - self.turned_centre[1]);
        [(self.centre[0] + self.cos * x + self.sin * y) as f32, (self.centre[1] - self.sin * x + self.cos * y) as f32]
    }
}

/// Sine and cosine of `degrees`, exact for quarter turns (so that they resample nothing).
fn sin_cos(degrees: f64) -> (f64, f64) {
    let snap = |v: f64| if v.abs() < 1e-12 { 0.0 } else { v };
    (snap(degrees.to_radians().sin()), snap(degrees.to_radians().cos()))
}

/// The first of `levels` (walking from one end of the grey levels) at which more than
/// `tail` pixels of `histogram` have been passed.
fn level_past_tail(histogram: &[usize; 256], tail: usize, mut levels: impl Iterator<Item = usize>) -> Option<usize> {
    let mut seen = 0;
    levels.find(|&level| {
        seen += histogram[level];
        seen > tail
    })
}

impl GrayImage {
    /// The image turned by `turn` (see [`TurnedView`]).
    fn turned(&self, turn: &Turn) -> GrayImage {
        let view = TurnedView { image: self, turn };
        let [width, height] = turn.turned_size;
        let pixels = (0..height).flat_map(|y| (0..width).map(move |x| (x, y))).map(|(x, y)| view.at(x, y)).collect();
        GrayImage { width, height, pixels }
    }
}

/// Grey pixels the shape predictor reads: an image, or a view of one turned.
pub trait GreyPixels {
    /// Width and height in pixels.
    fn size(&self) -> [u32; 2];
    /// The grey value (0–255) of the pixel `(x, y)`, which lies inside [`GreyPixels::size`].
    fn at(&self, x: u32, y: u32) -> f32;
}

impl GreyPixels for GrayImage {
    fn size(&self) -> [u32; 2] {
        [self.width, self.height]
    }

    fn at(&self, x: u32, y: u32) -> f32 {
        self.pixels[y as usize * self.width as usize + x as usize]
    }
}

/// An image turned by a [`Turn`], each pixel resampled when read (bilinear; the canvas
/// outside the image is mid-grey). The predictor reads a few thousand pixels of a face's
/// turned neighbourhood, which in a large photo has tens of millions.
struct TurnedView<'a> {
    image: &'a GrayImage,
    turn: &'a Turn,
}

impl GreyPixels for TurnedView<'_> {
    fn size(&self) -> [u32; 2] {
        self.turn.turned_size
    }

    fn at(&self, x: u32, y: u32) -> f32 {
        let image = self.image;
        let at = |x: i64, y: i64| {
            if x >= 0 && y >= 0 && x < image.width as i64 && y < image.height as i64 {
                image.pixels[(y * image.width as i64 + x) as usize]
            } else {
                128.0
            }
        };
        let [sx, sy] = self.turn.back([x as f32, y as f32]);
        let (x0, y0) = (sx.floor(), sy.floor());
        let (fx, fy) = (sx - x0, sy - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
        let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
        top * (1.0 - fy) + bottom * fy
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

    /// Whether the box holds the point `p` (pixels).
    pub fn contains(&self, p: [f32; 2]) -> bool {
        p[0] >= self.left && p[0] < self.left + self.width && p[1] >= self.top && p[1] < self.top + self.height
    }

    /// Distance from the box's centre to `p` (pixels).
    fn centre_distance(&self, p: [f32; 2]) -> f32 {
        (self.left + self.width / 2.0 - p[0]).hypot(self.top + self.height / 2.0 - p[1])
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
/// predictor on the detector's box mapped to dlib's framing, re-boxed
/// ([`landmarks_in_box`]); a turned or rolled face as in [`auto_landmarks_gray`].
pub fn auto_landmarks(image: &LinearImage, predictor: &ShapePredictor) -> Result<Vec<[f32; 2]>, AgeError> {
    auto_landmarks_of(&GrayImage::from_linear(image), predictor, FaceChoice::Largest)
}

/// Which face to landmark in a photo that shows several.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FaceChoice {
    /// The largest face the detector finds (a portrait's sitter).
    Largest,
    /// The face whose detector box holds this point (pixels of the upright photo, e.g. a
    /// click on the face); of several such boxes, the one whose centre is nearest.
    At([f32; 2]),
}

impl FaceChoice {
    /// The chosen face of `faces`, detected in the photo turned by `turn` (the point is
    /// turned with the photo).
    fn pick(self, faces: &[FaceBox], turn: Option<&Turn>) -> Option<FaceBox> {
        match self {
            FaceChoice::Largest => faces.iter().copied().max_by(|a, b| a.area().total_cmp(&b.area())),
            FaceChoice::At(point) => {
                let p = turn.map_or(point, |t| t.forward(point));
                faces
                    .iter()
                    .copied()
                    .filter(|f| f.contains(p))
                    .min_by(|a, b| a.centre_distance(p).total_cmp(&b.centre_distance(p)))
            }
        }
    }
}

/// Turns (degrees, clockwise on screen) in which a photo is searched for a face when none
/// is found upright. The detector finds faces rolled by up to about 35° (FG-NET's 041A21:
/// found at 35°, not at 50°), so 45° steps leave no gap. A scanned print or a photo whose
/// orientation tag was lost is often a quarter turn off.
const SEARCH_TURNS: [f64; 7] = [90.0, -90.0, 180.0, 45.0, -45.0, 135.0, -135.0];

/// [`auto_landmarks`] on an already converted grey image. When the photo shows no upright
/// face, it is searched turned by quarter and eighth turns (the largest face, or the one
/// [`auto_landmarks_of`] is asked for, of the turn with the most confident one), and the
/// landmarks found are turned back into the photo's coordinates (the fit takes any roll).
/// A face still rolled by more than 15° is predicted again with its eyes levelled.
/// Landmarks that move when the photo turns by a few degrees (an upright shape put on a
/// face rolled by 30–40°) compete with those of the face found in the photo turned by
/// ±45°, and the steadier ones are returned.
pub fn auto_landmarks_gray(gray: &GrayImage, predictor: &ShapePredictor) -> Result<Vec<[f32; 2]>, AgeError> {
    auto_landmarks_of(gray, predictor, FaceChoice::Largest)
}

/// [`auto_landmarks_gray`] of the face `choice` names. A dim photo in which no face is
/// found is searched again with its grey levels stretched ([`GrayImage::stretched_if_dim`]).
pub fn auto_landmarks_of(
    gray: &GrayImage,
    predictor: &ShapePredictor,
    choice: FaceChoice,
) -> Result<Vec<[f32; 2]>, AgeError> {
    let not_found = match landmarks_of_face(gray, predictor, choice) {
        Err(not_found @ AgeError::Invalid(_)) => not_found,
        found => return found,
    };
    match gray.stretched_if_dim() {
        Some(stretched) => landmarks_of_face(&stretched, predictor, choice).map_err(|_| not_found),
        None => Err(not_found),
    }
}

/// [`auto_landmarks_of`] on the grey levels as they are.
fn landmarks_of_face(
    gray: &GrayImage,
    predictor: &ShapePredictor,
    choice: FaceChoice,
) -> Result<Vec<[f32; 2]>, AgeError> {
    let (points, turned_by) = found_landmarks(gray, predictor, choice)?;
    let points = with_level_eyes(gray, predictor, points, turned_by);
    let instability = turn_instability(gray, predictor, &points);
    if instability <= STABLE_NME {
        return Ok(points);
    }
    // Landmarks that move when the photo turns a little may be an upright shape placed on
    // a rolled face: the face found in the photo turned by ±45° from there competes.
    let mut best = (instability, points);
    for degrees in [turned_by + 45.0, turned_by - 45.0] {
        let Some(found) = TurnedFace::find(gray, degrees, choice)? else { continue };
        let candidate = with_level_eyes(gray, predictor, found.landmarks(predictor), degrees);
        let instability = turn_instability(gray, predictor, &candidate);
        if instability < best.0 {
            best = (instability, candidate);
        }
    }
    Ok(best.1)
}

/// `points` predicted again, from their own box, on their neighbourhood of the photo
/// turned by `degrees` ([`turn_around`]), in the photo's coordinates.
fn predicted_on_turn(gray: &GrayImage, predictor: &ShapePredictor, points: &[[f32; 2]], degrees: f64) -> Vec<[f32; 2]> {
    let turn = turn_around(points, degrees);
    let turned = TurnedView { image: gray, turn: &turn };
    let start = predictor.box_for(&points.iter().map(|&p| turn.forward(p)).collect::<Vec<_>>());
    landmarks_in_box(&turned, predictor, &start).into_iter().map(|p| turn.back(p)).collect()
}

/// The turn by `degrees` of the photo's neighbourhood of `points`: a square 2.5 times
/// their extent.
fn turn_around(points: &[[f32; 2]], degrees: f64) -> Turn {
    let point_box = PointBox::of(points);
    let extent = point_box.larger_side().max(1.0);
    Turn::around(point_box.centre(), (2.5 * extent).ceil() as u32, degrees)
}

/// How far landmarks move (NME) when predicted again, from their own box, on the photo
/// turned by ±[`WOBBLE_DEGREES`] about their eye line's roll. Landmarks on the face
/// barely move; an upright shape the predictor placed on a face rolled by 30–40° does.
fn turn_instability(gray: &GrayImage, predictor: &ShapePredictor, points: &[[f32; 2]]) -> f32 {
    let Some(roll) = eye_line_roll(points) else { return f32::INFINITY };
    let mut sum = 0.0;
    for wobble in [-WOBBLE_DEGREES, WOBBLE_DEGREES] {
        let again = predicted_on_turn(gray, predictor, points, wobble - roll as f64);
        sum += faceage_formats::landmarks::nme(&again, points);
    }
    if sum.is_nan() {
        f32::INFINITY
    } else {
        sum / 2.0
    }
}

/// The turn [`turn_instability`] tries on either side.
const WOBBLE_DEGREES: f64 = 12.0;

/// Instability up to which landmarks are taken as they are. On FG-NET's upright photos
/// the instability of landmarks within NME 0.05 of the right ones has median 0.008, 95th
/// percentile 0.017 (photos turned by 20–40°: 0.014–0.017; measured turning the whole
/// photo rather than the face's neighbourhood).
const STABLE_NME: f32 = 0.03;

/// Roll (degrees, clockwise on screen) of the line from the centre of the eye on the
/// image's left to that of the other (iBUG points 36–41 and 42–47).
fn eye_line_roll(points: &[[f32; 2]]) -> Option<f32> {
    let (left, right) = eye_centres(points)?;
    Some((right[1] - left[1]).atan2(right[0] - left[0]).to_degrees())
}

/// Rolls beyond which the landmarks are predicted again on the photo turned so that the
/// eyes are level. The predictor learnt near-upright faces: on 102 FG-NET photos turned
/// by 10°, 20°, 30° and 40°, its landmarks depart from the upright photo's by NME 0.008,
/// 0.014, 0.045 and 0.135; levelled, by 0.008, 0.008, 0.026 and 0.079. What is left at
/// 30° and 40° are faces the detector finds but whose landmarks come out upright, eyes
/// level, in the wrong place (5 and 15 of the 102), so their roll cannot be read off:
/// [`turn_instability`] catches those (then 0.007 and 0.008, none of the 102 off by
/// more than 0.05).
const LEVEL_EYES_FROM_DEGREES: f32 = 15.0;

/// `points`, found on the photo turned by `turned_by` degrees, predicted again on the
/// photo turned upright by their eye line's roll, when that turn left more than
/// [`LEVEL_EYES_FROM_DEGREES`] of it.
fn with_level_eyes(
    gray: &GrayImage,
    predictor: &ShapePredictor,
    points: Vec<[f32; 2]>,
    turned_by: f64,
) -> Vec<[f32; 2]> {
    let Some(roll) = eye_line_roll(&points) else { return points };
    // A turn by t clockwise brings a face rolled by −t upright.
    let left_after_turn = (roll + turned_by as f32 + 540.0).rem_euclid(360.0) - 180.0;
    if left_after_turn.abs() <= LEVEL_EYES_FROM_DEGREES {
        return points;
    }
    predicted_on_turn(gray, predictor, &points, -roll as f64)
}

/// The landmarks of the chosen face found upright or, failing that, in the turn of the
/// photo ([`SEARCH_TURNS`]) the detector is most confident in; and that turn (degrees).
fn found_landmarks(
    gray: &GrayImage,
    predictor: &ShapePredictor,
    choice: FaceChoice,
) -> Result<(Vec<[f32; 2]>, f64), AgeError> {
    let upright = detect_faces_gray(gray)?;
    if let Some(face) = choice.pick(&upright, None) {
        return Ok((landmarks_in_box(gray, predictor, &face.dlib_like()), 0.0));
    }
    // A large photo may show a face smaller than its working size resolves (upright only:
    // a photo turned on its side is most often a scanned print, which is small).
    let small = detect_small_faces_gray(gray)?;
    if let Some(face) = choice.pick(&small, None) {
        return Ok((landmarks_in_box(gray, predictor, &face.dlib_like()), 0.0));
    }
    let mut best: Option<(f64, TurnedFace)> = None;
    for degrees in SEARCH_TURNS {
        if let Some(found) = TurnedFace::find(gray, degrees, choice)? {
            if best.as_ref().is_none_or(|(_, b)| found.face.score > b.face.score) {
                best = Some((degrees, found));
            }
        }
    }
    let Some((degrees, found)) = best else {
        let size = format!("{}×{}", gray.width, gray.height);
        let smallest = smallest_face_px(gray);
        return Err(AgeError::Invalid(match choice {
            FaceChoice::Largest => {
                format!(
                    "no face found in the {size} photo, upright (faces down to {smallest} px across) or turned in \
                     steps of 45° (give a landmark file instead)"
                )
            }
            FaceChoice::At([x, y]) => format!(
                "no face found at ({x}, {y}) in the {size} photo, upright (faces down to {smallest} px across) or \
                 turned in steps of 45°; upright faces \
                 found: {}",
                listed_boxes(&[upright, small].concat())
            ),
        }));
    };
    Ok((found.landmarks(predictor), degrees))
}

/// Face boxes as `left,top width×height`, for an error that lets the user pick one.
fn listed_boxes(faces: &[FaceBox]) -> String {
    if faces.is_empty() {
        return "none".into();
    }
    let boxes: Vec<String> =
        faces.iter().map(|f| format!("{:.0},{:.0} {:.0}×{:.0}", f.left, f.top, f.width, f.height)).collect();
    boxes.join("; ")
}

/// The chosen face the detector finds in the whole photo turned by some angle.
struct TurnedFace {
    turn: Turn,
    turned: GrayImage,
    face: FaceBox,
}

impl TurnedFace {
    fn find(gray: &GrayImage, degrees: f64, choice: FaceChoice) -> Result<Option<TurnedFace>, AgeError> {
        let turn = Turn::new(gray.width, gray.height, degrees);
        let turned = gray.turned(&turn);
        Ok(choice.pick(&detect_faces_gray(&turned)?, Some(&turn)).map(|face| TurnedFace { turn, turned, face }))
    }

    /// Its landmarks ([`landmarks_in_box`]) in the photo's coordinates.
    fn landmarks(&self, predictor: &ShapePredictor) -> Vec<[f32; 2]> {
        let points = landmarks_in_box(&self.turned, predictor, &self.face.dlib_like());
        points.into_iter().map(|p| self.turn.back(p)).collect()
    }
}

/// Shape-predictor passes: the first on the detector's box, each further one on the box
/// the previous landmarks give ([`ShapePredictor::box_for`]). The detector's box jitters
/// by several per cent with the photo's resolution, and the predictor's landmarks follow
/// it; re-boxing takes most of that dependence out. On FG-NET's 817 detected faces
/// (`landmark_bench`), moving the box by 5 % or scaling it by 8 % moves the landmarks by
/// NME 0.0099 after one pass, 0.0061, 0.0046, 0.0038 and 0.0035 after two to five; the
/// error against the manual landmarks goes from 0.0473 to 0.0457 at four.
pub const PREDICTOR_PASSES: usize = 4;

/// Landmarks of the face in `face` after [`PREDICTOR_PASSES`] re-boxed passes.
pub fn landmarks_in_box(gray: &impl GreyPixels, predictor: &ShapePredictor, face: &FaceBox) -> Vec<[f32; 2]> {
    let mut points = predictor.predict_parts(gray, face);
    for _ in 1..PREDICTOR_PASSES {
        points = predictor.predict_parts(gray, &predictor.box_for(&points));
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    /// FG-NET's folder and dlib's predictor, or None (with a note) when either is missing.
    fn fgnet_and_predictor() -> Option<(std::path::PathBuf, ShapePredictor)> {
        let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/fgnet");
        let model = std::path::Path::new(DEFAULT_MODEL_PATH);
        if !data.is_dir() || !model.exists() {
            eprintln!("skipping: FG-NET or {DEFAULT_MODEL_PATH} missing");
            return None;
        }
        Some((data, ShapePredictor::load(model).unwrap()))
    }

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

    /// Re-boxing makes the landmarks depend less on where the detector put its box: with
    /// the box moved by 5 % of its size, the landmarks move less after the re-boxed passes
    /// than after one pass.
    #[test]
    fn reboxed_landmarks_follow_the_box_less() {
        let Some((data, predictor)) = fgnet_and_predictor() else { return };
        let (mut one_pass, mut reboxed) = (0.0f32, 0.0f32);
        for name in ["003A35", "013A25", "025A23", "041A21", "045A32", "058A17"] {
            let image = crate::read_photo(&data.join(format!("images/{name}.JPG"))).unwrap();
            let gray = GrayImage::from_linear(&image);
            let face = detect_faces_gray(&gray).unwrap()[0].dlib_like();
            let moved = FaceBox { left: face.left + 0.05 * face.width, top: face.top - 0.05 * face.height, ..face };
            let nme = faceage_formats::landmarks::nme;
            one_pass += nme(&predictor.predict_parts(&gray, &moved), &predictor.predict_parts(&gray, &face));
            reboxed += nme(&landmarks_in_box(&gray, &predictor, &moved), &landmarks_in_box(&gray, &predictor, &face));
        }
        assert!(reboxed < 0.7 * one_pass, "re-boxed {reboxed} against one pass {one_pass}");
    }

    /// An underexposed photo and a washed-out one, in which the detector finds no face,
    /// give about the landmarks of the photo itself; one with enough contrast is not
    /// stretched.
    #[test]
    fn dim_photos_are_landmarked_with_their_levels_stretched() {
        let Some((data, predictor)) = fgnet_and_predictor() else { return };
        for name in ["003A35", "041A21", "045A32"] {
            let photo = GrayImage::from_linear(&crate::read_photo(&data.join(format!("images/{name}.JPG"))).unwrap());
            assert!(photo.stretched_if_dim().is_none(), "{name}");
            let truth = auto_landmarks_gray(&photo, &predictor).unwrap();
            let dimmed = |level: &dyn Fn(f32) -> f32| GrayImage {
                pixels: photo.pixels.iter().map(|&v| level(v).round()).collect(),
                ..photo.clone()
            };
            for (what, dim) in [("dark", dimmed(&|v| 0.15 * v)), ("washed out", dimmed(&|v| 128.0 + 0.2 * (v - 128.0)))]
            {
                assert!(detect_faces_gray(&dim).unwrap().is_empty(), "{name} {what}: a face found, nothing to test");
                let found = auto_landmarks_gray(&dim, &predictor).unwrap();
                let error = faceage_formats::landmarks::nme(&found, &truth);
                eprintln!("{name} {what}: NME {error}");
                assert!(error < 0.03, "{name} {what}: NME {error} against the photo's own landmarks");
            }
        }
    }

    /// A photo lying on its side, upside down or turned by 135° gives the landmarks of the
    /// upright photo, turned with it.
    #[test]
    fn turned_photos_give_the_upright_landmarks() {
        let Some((data, predictor)) = fgnet_and_predictor() else { return };
        let upright = GrayImage::from_linear(&crate::read_photo(&data.join("images/041A21.JPG")).unwrap());
        let truth = auto_landmarks_gray(&upright, &predictor).unwrap();
        for degrees in [90.0, 180.0, -135.0] {
            let turn = Turn::new(upright.width, upright.height, degrees);
            let photo = upright.turned(&turn);
            assert!(detect_faces_gray(&photo).unwrap().is_empty(), "{degrees}°: found upright, nothing to test");
            let found = auto_landmarks_gray(&photo, &predictor).unwrap();
            let back: Vec<[f32; 2]> = found.iter().map(|&p| turn.back(p)).collect();
            let error = faceage_formats::landmarks::nme(&back, &truth);
            // Quarter turns move pixels exactly; the 135° turn resamples the photo twice.
            let limit = if degrees % 90.0 == 0.0 { 1e-4 } else { 0.02 };
            assert!(error < limit, "{degrees}°: NME {error} against the upright landmarks");
        }
    }

    /// A face rolled by 20° gets nearer the upright photo's landmarks with its eyes
    /// levelled than without.
    #[test]
    fn levelled_eyes_follow_a_rolled_face() {
        let Some((data, predictor)) = fgnet_and_predictor() else { return };
        let (mut unlevelled, mut levelled) = (0.0f32, 0.0f32);
        for name in ["003A35", "013A25", "025A23", "041A21", "058A17"] {
            let upright = GrayImage::from_linear(&crate::read_photo(&data.join(format!("images/{name}.JPG"))).unwrap());
            let truth = found_landmarks(&upright, &predictor, FaceChoice::Largest).unwrap().0;
            let turn = Turn::new(upright.width, upright.height, 20.0);
            let photo = upright.turned(&turn);
            let back = |points: Vec<[f32; 2]>| points.into_iter().map(|p| turn.back(p)).collect::<Vec<_>>();
            let nme = faceage_formats::landmarks::nme;
            unlevelled += nme(&back(found_landmarks(&photo, &predictor, FaceChoice::Largest).unwrap().0), &truth);
            levelled += nme(&back(auto_landmarks_gray(&photo, &predictor).unwrap()), &truth);
        }
        assert!(levelled < 0.7 * unlevelled, "levelled {levelled} against {unlevelled}");
    }

    /// Faces rolled by 40° on which the predictor, started from the upright detector's
    /// box, places an upright shape (NME 0.37–0.75 before the instability test) get their
    /// landmarks from the turn that brings them nearer upright.
    #[test]
    fn faces_rolled_by_forty_degrees_are_found() {
        let Some((data, predictor)) = fgnet_and_predictor() else { return };
        for name in ["002A21", "011A27", "029A22", "033A30"] {
            let upright = GrayImage::from_linear(&crate::read_photo(&data.join(format!("images/{name}.JPG"))).unwrap());
            let truth = found_landmarks(&upright, &predictor, FaceChoice::Largest).unwrap().0;
            let turn = Turn::new(upright.width, upright.height, 40.0);
            let found = auto_landmarks_gray(&upright.turned(&turn), &predictor).unwrap();
            let back: Vec<[f32; 2]> = found.into_iter().map(|p| turn.back(p)).collect();
            let error = faceage_formats::landmarks::nme(&back, &truth);
            assert!(error < 0.03, "{name} turned by 40°: NME {error} against the upright landmarks");
        }
    }

    #[test]
    fn quarter_turns_move_pixels_exactly() {
        let image = GrayImage { width: 3, height: 2, pixels: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0] };
        let turn = Turn::new(3, 2, 90.0);
        let turned = image.turned(&turn);
        // Clockwise: the left column, read bottom to top, becomes the top row.
        assert_eq!((turned.width, turned.height), (2, 3));
        assert_eq!(turned.pixels, vec![4.0, 1.0, 5.0, 2.0, 6.0, 3.0]);
        assert_eq!(turn.back([0.0, 0.0]), [0.0, 1.0]);
    }

    /// 041A21's face at its own size in a 6048×4032 photo is too small for the detector's
    /// working size; the finer search finds it, with the landmarks of the photo alone.
    #[test]
    fn a_small_face_in_a_large_photo_is_found() {
        let Some((data, predictor)) = fgnet_and_predictor() else { return };
        let photo = GrayImage::from_linear(&crate::read_photo(&data.join("images/041A21.JPG")).unwrap());
        let (w, h, left, top) = (6048u32, 4032u32, 2500u32, 1700u32);
        let mut pixels = vec![128.0f32; (w * h) as usize];
        for y in 0..photo.height {
            let row = &photo.pixels[(y * photo.width) as usize..((y + 1) * photo.width) as usize];
            let start = ((top + y) * w + left) as usize;
            pixels[start..start + photo.width as usize].copy_from_slice(row);
        }
        let large = GrayImage { width: w, height: h, pixels };
        assert!(detect_faces_gray(&large).unwrap().is_empty(), "found at the working size: nothing to test");
        let alone = auto_landmarks_gray(&photo, &predictor).unwrap();
        let found = auto_landmarks_gray(&large, &predictor).unwrap();
        let back: Vec<[f32; 2]> = found.iter().map(|p| [p[0] - left as f32, p[1] - top as f32]).collect();
        let error = faceage_formats::landmarks::nme(&back, &alone);
        assert!(error < 0.02, "NME {error} against the photo alone's landmarks");
    }

    /// Two FG-NET faces side by side: the largest is the default, a pixel inside the
    /// smaller one picks it (its landmarks as when it stands alone, shifted), and a pixel
    /// on neither names the boxes found.
    #[test]
    fn a_pixel_picks_one_face_of_several() {
        let Some((data, predictor)) = fgnet_and_predictor() else { return };
        let grey =
            |name: &str| GrayImage::from_linear(&crate::read_photo(&data.join(format!("images/{name}.JPG"))).unwrap());
        let (big, small) = (grey("001A29"), grey("041A21").downsampled(2));
        let (w, h) = (big.width + small.width, big.height.max(small.height));
        let mut pixels = vec![128.0f32; (w * h) as usize];
        for (image, left) in [(&big, 0), (&small, big.width)] {
            for y in 0..image.height {
                let row = &image.pixels[(y * image.width) as usize..((y + 1) * image.width) as usize];
                pixels[(y * w + left) as usize..(y * w + left + image.width) as usize].copy_from_slice(row);
            }
        }
        let both = GrayImage { width: w, height: h, pixels };
        let centre =
            |points: &[[f32; 2]]| points.iter().fold([0.0, 0.0], |c, p| [c[0] + p[0] / 68.0, c[1] + p[1] / 68.0]);
        let largest = auto_landmarks_of(&both, &predictor, FaceChoice::Largest).unwrap();
        assert!(centre(&largest)[0] < big.width as f32, "the largest face is the left one: {:?}", centre(&largest));
        let alone = auto_landmarks_of(&small, &predictor, FaceChoice::Largest).unwrap();
        let [cx, cy] = centre(&alone);
        let picked = auto_landmarks_of(&both, &predictor, FaceChoice::At([cx + big.width as f32, cy])).unwrap();
        let worst = picked
            .iter()
            .zip(&alone)
            .map(|(p, a)| (p[0] - a[0] - big.width as f32).hypot(p[1] - a[1]))
            .fold(0.0f32, f32::max);
        assert!(worst < 1.0, "the picked face's landmarks depart from its own by {worst} px");
        match auto_landmarks_of(&both, &predictor, FaceChoice::At([2.0, h as f32 - 2.0])) {
            Err(AgeError::Invalid(m)) => {
                assert!(m.contains("no face found at (2, ") && m.matches('×').count() >= 3, "{m}")
            }
            other => panic!("expected a no-face error, got {other:?}"),
        }
    }

    /// On real photos the automatic landmarks land near the manual FG-NET ones, also
    /// where the two markups differ and `FGNET_TO_IBUG` places iBUG's points (brows,
    /// nose bridge, nose's lower edge, inner lips). On these nine photos those points
    /// measure 0.025; with the table before those conventions they measured 0.054.
    #[test]
    fn fgnet_auto_landmarks_are_close_to_the_manual_ones() {
        let Some((data, predictor)) = fgnet_and_predictor() else { return };
        const CONVENTION_POINTS: [usize; 17] = [18, 19, 20, 23, 24, 25, 27, 28, 29, 32, 34, 60, 61, 63, 64, 65, 67];
        let mut errors = Vec::new();
        let mut convention_errors = Vec::new();
        for name in ["001A02", "008A35", "016A16", "025A03", "033A30", "041A04", "049A06", "058A17", "068A00"] {
            let Ok(image) = crate::read_photo(&data.join(format!("images/{name}.JPG"))) else { continue };
            let pts = data.join(format!("points/{}.pts", name.replacen('A', "a", 1)));
            let truth = faceage_formats::landmarks::read_fgnet_pts(&pts, None).unwrap();
            let auto = auto_landmarks(&image, &predictor).unwrap();
            let d = |a: [f32; 2], b: [f32; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            let iod = d(truth[36], truth[45]);
            errors.push((17..68).map(|i| d(auto[i], truth[i])).sum::<f32>() / 51.0 / iod);
            let convention = CONVENTION_POINTS.iter().map(|&i| d(auto[i], truth[i])).sum::<f32>();
            convention_errors.push(convention / CONVENTION_POINTS.len() as f32 / iod);
        }
        assert!(errors.len() >= 8, "only {} FG-NET photos read", errors.len());
        let mean = errors.iter().sum::<f32>() / errors.len() as f32;
        assert!(mean < 0.08, "NME {mean} (per photo {errors:?})");
        let convention = convention_errors.iter().sum::<f32>() / convention_errors.len() as f32;
        assert!(convention < 0.035, "NME {convention} where the markups differ (per photo {convention_errors:?})");
    }
}
