//! Greying the hair round the face when ageing.
//!
//! The thesis names grey hair as the next priority (§8.6: "Gray hair has a large
//! influence on how we perceive someone's age. Especially ageing people with dark hair
//! looks unnatural."); its model covers the face only. Here the hair beside and above the
//! face is found in the photo from the 68 landmarks and colour alone, and moved towards a
//! grey of the photo's light by the share of hair that greys between the two ages.
//!
//! Finding the hair (`HairMask::find`) works on a coarse grid of cells (a 24th of the
//! eye distance), in a frame of the face (x along the eyes, y up, in eye distances):
//! - the skin's colour is learnt on the cheeks and the nose's bridge, the hair's on the
//!   cells above the brows that are not skin-like, the background's beside and above the
//!   head, where the head's ellipse ends;
//! - a cell is hair as far as its colour is near the hair's, far from the skin's and
//!   nearer the hair's than the background's, inside a head-shaped prior that fades out
//!   at the shoulders, outside the face below the brows, and connected to the hair seen
//!   above the brows.
//!
//! No hair there (a bald head, a hat the skin's colour, hair and background alike) gives
//! no mask, and the photo's hair stays as it is. Rejuvenation gives grey hair back the
//! colour of the brows where they are darker than the hair (the brows keep their pigment
//! longer; the colour grey hair once had is not in the photo); otherwise it leaves the
//! hair.

use faceage_formats::image::{luminance, LinearImage};
use rayon::prelude::*;

use crate::blur::gaussian_blur;
use crate::details::skin::{colour_features, robust_centre_spread};
use crate::fit::eye_centres;
use crate::polygon::{distance_to_segment, inside_polygon};
use crate::{AgeError, AGE_RANGE};

/// Cells per eye distance: fine enough for a hairline, coarse enough that a strand's
/// highlight does not decide a cell.
const CELLS_PER_EYE_DISTANCE: f32 = 24.0;
/// The searched frame round the face, in eye distances from the eyes' midpoint (x along
/// the eyes, y up): beside the head, up to its top and down to the shoulders.
const FRAME_X: f32 = 2.4;
const FRAME_Y: (f32, f32) = (-2.0, 3.2);
/// The head's prior ellipse (centre height, half width, half height, eye distances) and
/// how far beyond it (in its own radius) the prior fades to zero.
const HEAD: (f32, f32, f32) = (0.5, 1.55, 2.0);
const HEAD_FADE: f32 = 0.2;
/// The background's colours are learnt beyond the prior and above this height.
const BACKGROUND_Y: f32 = 2.9;
/// Below this share of the grid beyond the prior, the photo's side edges count as background.
const MIN_BACKGROUND_SHARE: f32 = 0.05;
/// How far (eye distances) the head's centre moves behind a face turned fully aside.
const HEAD_SHIFT_PER_TURN: f32 = 1.2;
/// The prior fades between these heights (hair down to the shoulders is greyed down to
/// the chin's height and fades below: the clothes there are often hair-dark).
const LOW_FADE: (f32, f32) = (-1.0, -1.8);
/// The hair's colour is learnt this high above the brows' top, within this half width.
const SEED_HEIGHTS: (f32, f32) = (0.5, 1.7);
const SEED_HALF_WIDTH: f32 = 0.8;
/// At least this share of the seed zone must look unlike skin for the photo to show hair.
const MIN_SEED_SHARE: f32 = 0.2;
/// Normalised colour distances (robust z-scores, summed in squares): a cell is skin-like
/// below `SKIN_LIKE` and hair-like below `HAIR_LIKE`; memberships fade over `FADE`.
const SKIN_LIKE: f32 = 3.0;
const HAIR_LIKE: f32 = 2.0;
const FADE: f32 = 1.5;
/// Smallest spreads of the colour models (log luminance, log chroma ratios) so that one
/// even patch does not make every other cell infinitely far.
const SKIN_SPREAD_FLOOR: [f32; 3] = [0.08, 0.03, 0.04];
/// The scale of hair and background colours' features: one unit is a clear difference.
const COLOUR_SCALE: [f32; 3] = [0.25, 0.08, 0.1];
/// Fully grey hair's brightness as a share of the cheeks' (white hair shows about the
/// skin's brightness in the same light; grey strands among dark ones less, which the
/// greying share's blend gives).
const GREY_SHARE_OF_SKIN: f32 = 0.9;
/// The hair's own light and dark (strands, the head's shading) are kept as their ratio
/// to the local mean, within these bounds: dark hair's noise is not amplified into grey
/// speckle.
const TEXTURE_RANGE: (f32, f32) = (0.25, 3.0);
/// The brows are sampled up to this far (eye distances) from their landmark lines, with
/// weights that add up to at least this many cells (see [`brow_colour`]); their colour is
/// the hair's pigment when darker than this share of the hair's mean luminance.
const BROW_REACH: f32 = 0.06;
const MIN_BROW_CELLS: usize = 6;
const PIGMENT_DARKER: f32 = 0.8;
/// Partly grey hair is grey strands among coloured ones, not a uniform tint: the strands
/// brighter than their surround grey first, by their ratio to it up to this factor (a
/// bright pixel at the mask's soft edge is more likely background than a strand).
const STRAND_LIMIT: f32 = 1.5;

/// How much of a person's hair is grey at an age: a logistic curve, steerable because
/// people grey at very different ages.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct GreyingCurve {
    /// The age at which half the hair is grey.
    pub half_grey_age: f32,
    /// Years over which the grey share rises from 27 % to 73 % (the logistic's scale × 2).
    pub spread_years: f32,
}

impl Default for GreyingCurve {
    /// Half grey at 55, rising over 16 years: 13 % at 40, 35 % at 50, 65 % at 60, 87 % at 70.
    /// A round default, not a fit to data (FG-NET's prints and dyed hair would confound
    /// one): set it for the person.
    fn default() -> Self {
        Self { half_grey_age: 55.0, spread_years: 16.0 }
    }
}

impl GreyingCurve {
    /// The error [`crate::Ager::new`] gives for a curve that is not one: a half-grey age
    /// outside the ages the runtime takes, or a spread that is not a positive number of
    /// years.
    pub fn check(&self) -> Result<(), AgeError> {
        if !AGE_RANGE.contains(&self.half_grey_age) {
            return Err(AgeError::Invalid(format!(
                "the half-grey age {} lies outside {}…{}",
                self.half_grey_age,
                AGE_RANGE.start(),
                AGE_RANGE.end()
            )));
        }
        if !(self.spread_years > 0.0 && self.spread_years.is_finite()) {
            return Err(AgeError::Invalid(format!(
                "the greying spread {} is not a positive number of years",
                self.spread_years
            )));
        }
        Ok(())
    }

    /// The share of hair grey at `age`.
    pub fn grey_share(&self, age: f32) -> f32 {
        let scale = (self.spread_years / 2.0).max(1e-3);
        1.0 / (1.0 + (-(age - self.half_grey_age) / scale).exp())
    }

    /// The share of the still coloured hair at `from` that is grey at `to` (0 when
    /// rejuvenating).
    pub fn greying_between(&self, from: f32, to: f32) -> f32 {
        let (a, b) = (self.grey_share(from), self.grey_share(to));
        if b <= a {
            0.0
        } else {
            ((b - a) / (1.0 - a).max(1e-6)).clamp(0.0, 1.0)
        }
    }

    /// The share of the grey hair at `from` that still had its colour at `to` (0 when
    /// ageing).
    pub fn colouring_between(&self, from: f32, to: f32) -> f32 {
        let (a, b) = (self.grey_share(from), self.grey_share(to));
        if b >= a {
            0.0
        } else {
            ((a - b) / a.max(1e-6)).clamp(0.0, 1.0)
        }
    }
}

/// The face's frame in the photo: origin between the eyes, unit the eye distance.
#[derive(Clone, Copy, Debug)]
struct FaceFrame {
    origin: [f32; 2],
    /// Unit vector along the eyes (towards the image's right for an upright face) and up.
    across: [f32; 2],
    up: [f32; 2],
    eye_distance: f32,
}

impl FaceFrame {
    fn of(landmarks: &[[f32; 2]]) -> Option<Self> {
        if landmarks.len() < 68 {
            return None;
        }
        let (left, right) = eye_centres(landmarks)?;
        let d = [right[0] - left[0], right[1] - left[1]];
        let eye_distance = d[0].hypot(d[1]);
        if eye_distance.is_nan() || eye_distance <= 1.0 {
            return None;
        }
        let across = [d[0] / eye_distance, d[1] / eye_distance];
        let origin = [(left[0] + right[0]) / 2.0, (left[1] + right[1]) / 2.0];
        let mut up = [across[1], -across[0]];
        let chin = landmarks[8];
        if (chin[0] - origin[0]) * up[0] + (chin[1] - origin[1]) * up[1] > 0.0 {
            up = [-up[0], -up[1]];
        }
        Some(Self { origin, across, up, eye_distance })
    }

    /// A photo point in the frame.
    fn face_point(&self, p: [f32; 2]) -> [f32; 2] {
        let d = [p[0] - self.origin[0], p[1] - self.origin[1]];
        let s = self.eye_distance;
        [(d[0] * self.across[0] + d[1] * self.across[1]) / s, (d[0] * self.up[0] + d[1] * self.up[1]) / s]
    }

    /// A frame point in the photo.
    fn photo_point(&self, f: [f32; 2]) -> [f32; 2] {
        let s = self.eye_distance;
        [
            self.origin[0] + s * (f[0] * self.across[0] + f[1] * self.up[0]),
            self.origin[1] + s * (f[0] * self.across[1] + f[1] * self.up[1]),
        ]
    }
}

/// A colour model: per feature ([`colour_features`]) median and robust spread.
#[derive(Clone, Copy, Debug)]
struct ColourModel {
    median: [f32; 3],
    spread: [f32; 3],
}

impl ColourModel {
    fn of(samples: &[[f32; 3]], floor: [f32; 3]) -> Option<Self> {
        (samples.len() >= 4).then(|| {
            let (median, spread) = robust_centre_spread(samples, floor);
            Self { median, spread }
        })
    }

    /// Root of the summed squared z-scores.
    fn distance(&self, f: [f32; 3]) -> f32 {
        (0..3).map(|k| ((f[k] - self.median[k]) / self.spread[k]).powi(2)).sum::<f32>().sqrt()
    }
}

/// A few colours, each a cluster of samples (k-means in features scaled by `scale`):
/// hair with its highlights and shadows, a background of several things.
#[derive(Clone, Debug)]
struct Palette {
    centres: Vec<[f32; 3]>,
    scale: [f32; 3],
}

impl Palette {
    const COLOURS: usize = 3;
    const ROUNDS: usize = 12;

    /// The palette of `samples` (deterministic: the first centre is the median, each next
    /// the sample farthest from those chosen), or `None` for fewer than 4 samples.
    fn of(samples: &[[f32; 3]], scale: [f32; 3]) -> Option<Self> {
        if samples.len() < 4 {
            return None;
        }
        let scaled: Vec<[f32; 3]> = samples.iter().map(|f| std::array::from_fn(|k| f[k] / scale[k])).collect();
        let (median, _) = robust_centre_spread(&scaled, [0.0; 3]);
        let mut centres = vec![median];
        while centres.len() < Self::COLOURS {
            let farthest =
                scaled.iter().copied().max_by(|a, b| nearest(&centres, *a).total_cmp(&nearest(&centres, *b)));
            match farthest {
                Some(f) if nearest(&centres, f) > 1.0 => centres.push(f),
                _ => break,
            }
        }
        for _ in 0..Self::ROUNDS {
            let mut sums = vec![([0.0f32; 3], 0usize); centres.len()];
            for f in &scaled {
                let k = (0..centres.len()).min_by(|&a, &b| squared(centres[a], *f).total_cmp(&squared(centres[b], *f)));
                if let Some(k) = k {
                    for (sum, v) in sums[k].0.iter_mut().zip(f) {
                        *sum += v;
                    }
                    sums[k].1 += 1;
                }
            }
            for (centre, (sum, n)) in centres.iter_mut().zip(sums) {
                if n > 0 {
                    *centre = sum.map(|v| v / n as f32);
                }
            }
        }
        Some(Self { centres, scale })
    }

    /// Distance (in scaled features) from `f` to the nearest colour.
    fn distance(&self, f: [f32; 3]) -> f32 {
        nearest(&self.centres, std::array::from_fn(|k| f[k] / self.scale[k]))
    }
}

fn squared(a: [f32; 3], b: [f32; 3]) -> f32 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

fn nearest(centres: &[[f32; 3]], f: [f32; 3]) -> f32 {
    centres.iter().map(|c| squared(*c, f)).fold(f32::INFINITY, f32::min).sqrt()
}

/// 1 below `at`, 0 above `at + FADE`, linear between.
fn below(d: f32, at: f32) -> f32 {
    (1.0 - (d - at) / FADE).clamp(0.0, 1.0)
}

/// The hair round a face, as a soft mask on a coarse grid of the photo.
#[derive(Clone, Debug)]
pub(crate) struct HairMask {
    /// The grid's first cell's corner in the photo and its cells' side (pixels).
    x0: f32,
    y0: f32,
    cell: f32,
    w: usize,
    h: usize,
    /// Per cell: how much it is hair (0…1).
    weight: Vec<f32>,
    /// Per cell: the hair's mean luminance round it (what its strands' light is kept against).
    mean_luminance: Vec<f32>,
    /// The colour fully grey hair takes in this photo's light.
    grey: [f32; 3],
    /// The colour the hair's pigment gives in this photo: the brows', when they are
    /// darker than the hair (grey hair's colour before it greyed is not in the photo; the
    /// brows keep theirs longer). `None`: rejuvenation leaves the hair.
    pigment: Option<[f32; 3]>,
}

impl HairMask {
    /// The hair beside and above the face with 68 `landmarks` (iBUG order, pixels), or
    /// `None` where the photo shows none that can be told from skin and background.
    pub fn find(photo: &LinearImage, landmarks: &[[f32; 2]]) -> Option<Self> {
        let frame = FaceFrame::of(landmarks)?;
        let cell = (frame.eye_distance / CELLS_PER_EYE_DISTANCE).max(1.0);
        // The grid covers the frame's box in the photo.
        let corners = [[-FRAME_X, FRAME_Y.0], [FRAME_X, FRAME_Y.0], [-FRAME_X, FRAME_Y.1], [FRAME_X, FRAME_Y.1]]
            .map(|c| frame.photo_point(c));
        let (pw, ph) = (photo.width as f32, photo.height as f32);
        let x0 = corners.iter().map(|c| c[0]).fold(f32::INFINITY, f32::min).max(0.0).floor();
        let y0 = corners.iter().map(|c| c[1]).fold(f32::INFINITY, f32::min).max(0.0).floor();
        let x1 = corners.iter().map(|c| c[0]).fold(f32::NEG_INFINITY, f32::max).min(pw);
        let y1 = corners.iter().map(|c| c[1]).fold(f32::NEG_INFINITY, f32::max).min(ph);
        if x1 <= x0 + cell || y1 <= y0 + cell {
            return None;
        }
        let (w, h) = (((x1 - x0) / cell).floor() as usize, ((y1 - y0) / cell).floor() as usize);
        let colours = cell_means(photo, x0, y0, cell, w, h);
        let centre = |i: usize| [x0 + ((i % w) as f32 + 0.5) * cell, y0 + ((i / w) as f32 + 0.5) * cell];
        let face_xy: Vec<[f32; 2]> = (0..w * h).map(|i| frame.face_point(centre(i))).collect();
        let feats: Vec<[f32; 3]> = colours.iter().map(|&c| colour_features(c)).collect();

        // Skin: round the cheeks' centres and the nose's bridge.
        let mid =
            |a: usize, b: usize| [(landmarks[a][0] + landmarks[b][0]) / 2.0, (landmarks[a][1] + landmarks[b][1]) / 2.0];
        let skin_points = [mid(2, 31), mid(14, 35), landmarks[28]].map(|p| frame.face_point(p));
        let skin_samples: Vec<[f32; 3]> = (0..w * h)
            .filter(|&i| skin_points.iter().any(|s| (face_xy[i][0] - s[0]).hypot(face_xy[i][1] - s[1]) < 0.18))
            .map(|i| feats[i])
            .collect();
        let skin = ColourModel::of(&skin_samples, SKIN_SPREAD_FLOOR)?;

        // Hair: the cells above the brows that do not look like skin.
        let brow_top = landmarks[17..27].iter().map(|&p| frame.face_point(p)[1]).fold(f32::NEG_INFINITY, f32::max);
        let in_seed_zone = |f: [f32; 2]| {
            f[0].abs() < SEED_HALF_WIDTH && f[1] > brow_top + SEED_HEIGHTS.0 && f[1] < brow_top + SEED_HEIGHTS.1
        };
        let zone: Vec<usize> = (0..w * h).filter(|&i| in_seed_zone(face_xy[i])).collect();
        let seeds: Vec<usize> = zone.iter().copied().filter(|&i| skin.distance(feats[i]) > SKIN_LIKE + FADE).collect();
        if zone.is_empty() || (seeds.len() as f32) < MIN_SEED_SHARE * zone.len() as f32 {
            return None;
        }
        let hair = Palette::of(&seeds.iter().map(|&i| feats[i]).collect::<Vec<_>>(), COLOUR_SCALE)?;

        // Background: beyond the head's prior and above the head. The head's centre lies
        // behind the face: a face turned aside shows the back of its head on the other side.
        let centre_x = -HEAD_SHIFT_PER_TURN * turn(landmarks);
        let ellipse = |f: [f32; 2]| (((f[0] - centre_x) / HEAD.1).powi(2) + ((f[1] - HEAD.0) / HEAD.2).powi(2)).sqrt();
        let in_margin = |f: [f32; 2]| (ellipse(f) > 1.0 + HEAD_FADE || f[1] > BACKGROUND_Y) && f[1] > -0.5;
        let mut background_samples: Vec<[f32; 3]> =
            (0..w * h).filter(|&i| in_margin(face_xy[i])).map(|i| feats[i]).collect();
        if (background_samples.len() as f32) < MIN_BACKGROUND_SHARE * (w * h) as f32 {
            // A photo cropped round the head: its left and right edges beside the head
            // are taken as background (hair that reaches them then greys only where its
            // colour is unlike theirs).
            let side = |i: usize| (i.is_multiple_of(w) || i % w == w - 1) && face_xy[i][1] > -0.5;
            background_samples.extend((0..w * h).filter(|&i| side(i)).map(|i| feats[i]));
        }
        let background = Palette::of(&background_samples, COLOUR_SCALE);

        // The face below the brows (jaw outline and brows) is never hair here: the brows
        // and a beard are the face model's own.
        let face_outline: Vec<[f32; 2]> =
            (0..17).chain((17..27).rev()).map(|k| frame.face_point(landmarks[k])).collect();
        let membership: Vec<f32> = (0..w * h)
            .into_par_iter()
            .map(|i| {
                let f = face_xy[i];
                let prior = (1.0 - (ellipse(f) - 1.0) / HEAD_FADE).clamp(0.0, 1.0)
                    * ((f[1] - LOW_FADE.1) / (LOW_FADE.0 - LOW_FADE.1)).clamp(0.0, 1.0);
                let on_face =
                    inside_polygon(f, &face_outline) || (f[0].abs() < 1.1 && f[1] < brow_top + 0.1 && f[1] > -1.0);
                if prior <= 0.0 || on_face {
                    return 0.0;
                }
                let dh = hair.distance(feats[i]);
                let not_skin = 1.0 - below(skin.distance(feats[i]), SKIN_LIKE);
                let not_background = match &background {
                    Some(b) => ((b.distance(feats[i]) - dh) / FADE).clamp(0.0, 1.0),
                    None => 1.0,
                };
                prior * below(dh, HAIR_LIKE) * not_skin * not_background
            })
            .collect();
        let weight = connected_to(&membership, &seeds, w, h, 0.25);
        let weight = gaussian_blur(&weight, w, h, 1.5);
        if weight.iter().all(|&v| v < 0.05) {
            return None;
        }
        let lum: Vec<f32> = colours.iter().map(|&c| luminance(c).max(0.0)).collect();
        let weighted: Vec<f32> = lum.iter().zip(&weight).map(|(l, m)| l * m).collect();
        let (num, den) = (gaussian_blur(&weighted, w, h, 3.0), gaussian_blur(&weight, w, h, 3.0));
        let hair_luminance = weighted.iter().sum::<f32>() / weight.iter().sum::<f32>().max(1e-6);
        let mean_luminance = num
            .iter()
            .zip(&den)
            .map(|(n, d)| if *d > 1e-3 { (n / d).max(1e-4) } else { hair_luminance.max(1e-4) })
            .collect();
        // Grey in the photo's light: the grey-world tint of the searched frame, half way
        // to neutral (a print's cast is partly the skin's own colour).
        let mean = colours.iter().fold([0.0f32; 3], |s, c| [s[0] + c[0], s[1] + c[1], s[2] + c[2]]);
        let tint_lum = luminance(mean).max(1e-6);
        let skin_lum = skin.median[0].exp().max(0.01);
        let grey = mean.map(|m| GREY_SHARE_OF_SKIN * skin_lum * (0.5 + 0.5 * m / tint_lum));
        let pigment = brow_colour(landmarks, &frame, &face_xy, &colours, &feats, &skin)
            .filter(|&brows| luminance(brows) < PIGMENT_DARKER * hair_luminance);
        Some(Self { x0, y0, cell, w, h, weight, mean_luminance, grey, pigment })
    }

    /// The mask and mean luminance at photo point `(x, y)`, bilinearly (0 outside).
    fn at(&self, x: f32, y: f32) -> (f32, f32) {
        let gx = (x - self.x0) / self.cell - 0.5;
        let gy = (y - self.y0) / self.cell - 0.5;
        if gx < -0.5 || gy < -0.5 || gx > self.w as f32 - 0.5 || gy > self.h as f32 - 0.5 {
            return (0.0, 1.0);
        }
        let (gx, gy) = (gx.clamp(0.0, (self.w - 1) as f32), gy.clamp(0.0, (self.h - 1) as f32));
        let (ix, iy) = (gx.floor() as usize, gy.floor() as usize);
        let (jx, jy) = ((ix + 1).min(self.w - 1), (iy + 1).min(self.h - 1));
        let (tx, ty) = (gx - ix as f32, gy - iy as f32);
        let blend = |v: &[f32]| {
            let top = v[iy * self.w + ix] * (1.0 - tx) + v[iy * self.w + jx] * tx;
            let bottom = v[jy * self.w + ix] * (1.0 - tx) + v[jy * self.w + jx] * tx;
            top * (1.0 - ty) + bottom * ty
        };
        (blend(&self.weight), blend(&self.mean_luminance))
    }

    /// The hair's change from age `from` to `to` along `curve`: the colour it moves
    /// towards and the share that moves (grey when ageing; the pigment's colour when
    /// rejuvenating, if the photo shows it), or `None` for no change.
    pub fn change(&self, curve: &GreyingCurve, from: f32, to: f32) -> Option<([f32; 3], f32)> {
        let greying = curve.greying_between(from, to);
        let colouring = curve.colouring_between(from, to);
        if greying > 0.0 {
            Some((self.grey, greying))
        } else {
            self.pigment.filter(|_| colouring > 0.0).map(|p| (p, colouring))
        }
    }

    /// Moves `share` (0…1) of the hair in `image` towards `colour` (strands brighter than
    /// their surround first, each keeping its light and dark), the photo warped by
    /// `displacement` (a forward field: the photo's point `p` shows at `p + d(p)`; the
    /// mask, found on the photo, is read where each pixel came from).
    pub fn recolour(
        &self,
        image: &mut LinearImage,
        colour: [f32; 3],
        share: f32,
        displacement: impl Fn(f32, f32) -> [f32; 2] + Sync,
    ) {
        if share <= 0.0 {
            return;
        }
        let width = image.width as usize;
        let (r0, r1) = (
            self.y0.max(0.0) as usize,
            ((self.y0 + self.h as f32 * self.cell).ceil() as usize).min(image.height as usize),
        );
        let (c0, c1) = (self.x0.max(0.0) as usize, ((self.x0 + self.w as f32 * self.cell).ceil() as usize).min(width));
        image.pixels.par_chunks_mut(width.max(1)).enumerate().skip(r0).take(r1.saturating_sub(r0)).for_each(
            |(y, row)| {
                for (x, pixel) in row.iter_mut().enumerate().take(c1).skip(c0) {
                    let d = displacement(x as f32, y as f32);
                    let (m, mean) = self.at(x as f32 - d[0], y as f32 - d[1]);
                    if m <= 1e-3 {
                        continue;
                    }
                    let ratio = (luminance(*pixel).max(0.0) / mean).clamp(TEXTURE_RANGE.0, TEXTURE_RANGE.1);
                    let t = (share * ratio.min(STRAND_LIMIT)).min(1.0) * m;
                    for (v, c) in pixel.iter_mut().zip(colour) {
                        *v += t * (c * ratio - *v);
                    }
                }
            },
        );
    }
}

/// The brows' colour: the weighted mean of their darkest quarter of cells (by weight),
/// each cell weighted by its nearness to the brows' landmark lines (17–21, 22–26; 1 on a
/// line, 0 at [`BROW_REACH`] eye distances) and by how little it looks like skin; `None`
/// when the weights add up to fewer than [`MIN_BROW_CELLS`] cells.
///
/// Soft weights, not a cut: with a cut at the reach and at the skin distance, a cell
/// crossing either swapped whole into or out of the darkest quarter (003A61's rejuvenated
/// hair once changed by up to 16 levels after a last-bit change of the eye centres).
fn brow_colour(
    landmarks: &[[f32; 2]],
    frame: &FaceFrame,
    face_xy: &[[f32; 2]],
    colours: &[[f32; 3]],
    feats: &[[f32; 3]],
    skin: &ColourModel,
) -> Option<[f32; 3]> {
    let lines: Vec<[[f32; 2]; 2]> = [17..21, 22..26]
        .into_iter()
        .flatten()
        .map(|k| [frame.face_point(landmarks[k]), frame.face_point(landmarks[k + 1])])
        .collect();
    let nearness = |p: [f32; 2]| {
        let d = lines.iter().map(|&[a, b]| distance_to_segment(p, a, b)).fold(f32::INFINITY, f32::min);
        (1.0 - d / BROW_REACH).max(0.0)
    };
    let samples: Vec<([f32; 3], f32)> = (0..colours.len())
        .map(|i| (colours[i], nearness(face_xy[i]) * (1.0 - below(skin.distance(feats[i]), SKIN_LIKE))))
        .filter(|&(_, w)| w > 0.0)
        .collect();
    darkest_quarter_mean(samples, MIN_BROW_CELLS as f32)
}

/// The weighted mean colour of the darkest `(colour, weight)` samples that hold a quarter
/// of the weight (the cells the brow fills, not its edges' mix with skin; the sample at
/// the quarter counts in part); `None` when all weights add up to less than `min_weight`.
fn darkest_quarter_mean(mut samples: Vec<([f32; 3], f32)>, min_weight: f32) -> Option<[f32; 3]> {
    let total: f32 = samples.iter().map(|s| s.1).sum();
    if total.is_nan() || total < min_weight {
        return None;
    }
    samples.sort_by(|a, b| luminance(a.0).total_cmp(&luminance(b.0)));
    let (mut left, mut sum, mut taken) = (0.25 * total, [0.0f32; 3], 0.0f32);
    for (colour, weight) in samples {
        let w = weight.min(left);
        for k in 0..3 {
            sum[k] += w * colour[k];
        }
        taken += w;
        left -= w;
        if left <= 0.0 {
            break;
        }
    }
    Some(sum.map(|v| v / taken))
}

/// How far the face is turned, −1…1: the nose tip's offset between the jaw's two ends
/// (landmarks 0 and 16), positive when it lies nearer the image's right end.
fn turn(landmarks: &[[f32; 2]]) -> f32 {
    let d = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let (to_left, to_right) = (d(landmarks[30], landmarks[0]), d(landmarks[30], landmarks[16]));
    ((to_left - to_right) / (to_left + to_right).max(1e-6)).clamp(-1.0, 1.0)
}

/// The photo's mean colour in each cell of the grid.
fn cell_means(photo: &LinearImage, x0: f32, y0: f32, cell: f32, w: usize, h: usize) -> Vec<[f32; 3]> {
    let pw = photo.width as usize;
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (cx, cy) = (i % w, i / w);
            let xa = (x0 + cx as f32 * cell) as usize;
            let ya = (y0 + cy as f32 * cell) as usize;
            let xb = ((x0 + (cx + 1) as f32 * cell) as usize).clamp(xa + 1, pw);
            let yb = ((y0 + (cy + 1) as f32 * cell) as usize).clamp(ya + 1, photo.height as usize);
            let mut s = [0.0f32; 3];
            let mut n = 0.0f32;
            for y in ya..yb {
                for p in &photo.pixels[y * pw + xa..y * pw + xb] {
                    for (sum, v) in s.iter_mut().zip(p) {
                        *sum += v;
                    }
                    n += 1.0;
                }
            }
            s.map(|v| v / n.max(1.0))
        })
        .collect()
}

/// `membership` where its cells above `threshold` connect (4-neighbours) to a cell of
/// `seeds`; 0 elsewhere.
fn connected_to(membership: &[f32], seeds: &[usize], w: usize, h: usize, threshold: f32) -> Vec<f32> {
    let mut kept = vec![false; w * h];
    let mut stack: Vec<usize> = seeds.iter().copied().filter(|&i| membership[i] > threshold).collect();
    for &i in &stack {
        kept[i] = true;
    }
    while let Some(i) = stack.pop() {
        let (x, y) = (i % w, i / w);
        let neighbours =
            [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < h).then(|| i + w)];
        for j in neighbours.into_iter().flatten() {
            if !kept[j] && membership[j] > threshold {
                kept[j] = true;
                stack.push(j);
            }
        }
    }
    membership.iter().zip(&kept).map(|(&m, &k)| if k { m } else { 0.0 }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const SKIN: [f32; 3] = [0.45, 0.3, 0.22];
    const HAIR: [f32; 3] = [0.05, 0.035, 0.025];
    const BACKGROUND: [f32; 3] = [0.5, 0.55, 0.6];

    /// 68 iBUG landmarks of a frontal face, 80 px between the eyes' centres at (160, 220)
    /// and (240, 220), the chin at (200, 370).
    fn landmarks() -> Vec<[f32; 2]> {
        let pi = std::f32::consts::PI;
        let ring = |n: usize, cx: f32, cy: f32, rx: f32, ry: f32| -> Vec<[f32; 2]> {
            (0..n).map(|i| 2.0 * pi * i as f32 / n as f32).map(|t| [cx - rx * t.cos(), cy - ry * t.sin()]).collect()
        };
        let mut p: Vec<[f32; 2]> = (0..17)
            .map(|i| pi * (1.0 - i as f32 / 16.0))
            .map(|t| [200.0 + 90.0 * t.cos(), 240.0 + 130.0 * t.sin()])
            .collect();
        p.extend((0..5).map(|i| [135.0 + 12.0 * i as f32, 195.0 - 6.0 * (i as f32 - 2.0).abs().mul_add(-1.0, 2.0)]));
        p.extend((0..5).map(|i| [217.0 + 12.0 * i as f32, 195.0 - 6.0 * (i as f32 - 2.0).abs().mul_add(-1.0, 2.0)]));
        p.extend((0..4).map(|i| [200.0, 225.0 + 13.0 * i as f32]));
        p.extend((0..5).map(|i| [185.0 + 7.5 * i as f32, 272.0]));
        p.extend(ring(6, 160.0, 220.0, 15.0, 6.0));
        p.extend(ring(6, 240.0, 220.0, 15.0, 6.0));
        p.extend(ring(12, 200.0, 305.0, 35.0, 12.0));
        p.extend(ring(8, 200.0, 305.0, 25.0, 4.0));
        p
    }

    /// Which part of the synthetic portrait a pixel shows.
    #[derive(Clone, Copy, PartialEq, Debug)]
    enum Part {
        Skin,
        Hair,
        Background,
    }

    /// A 400 × 500 portrait of the face of [`landmarks`]: skin inside the face's ellipse
    /// below the hairline (y = 150), hair over the head's ellipse round it, `background`
    /// beyond; every colour with a fixed pseudo-random texture of ±15 %.
    fn portrait(hair: Option<[f32; 3]>, background: [f32; 3]) -> (LinearImage, Vec<Part>) {
        portrait_with_brows(hair, background, None)
    }

    /// [`portrait`] with brows of colour `brows` (4 px either side of their landmark lines).
    fn portrait_with_brows(
        hair: Option<[f32; 3]>,
        background: [f32; 3],
        brows: Option<[f32; 3]>,
    ) -> (LinearImage, Vec<Part>) {
        let (w, h) = (400usize, 500usize);
        let points = landmarks();
        let on_brow = |p: [f32; 2]| {
            [17..21, 22..26].into_iter().flatten().any(|k| distance_to_segment(p, points[k], points[k + 1]) < 4.0)
        };
        let mut state = 7u64;
        let mut parts = Vec::with_capacity(w * h);
        let pixels = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let in_face = ((x - 200.0) / 92.0).powi(2) + ((y - 240.0) / 135.0).powi(2) < 1.0 && y > 150.0;
                let in_head = ((x - 200.0) / 120.0).powi(2) + ((y - 210.0) / 180.0).powi(2) < 1.0 && y < 300.0;
                let (part, colour) = match (in_face, in_head, hair) {
                    (true, _, _) if brows.is_some() && on_brow([x, y]) => (Part::Skin, brows.unwrap_or(SKIN)),
                    (true, _, _) | (false, true, None) => (Part::Skin, SKIN),
                    (false, true, Some(c)) => (Part::Hair, c),
                    _ => (Part::Background, background),
                };
                parts.push(part);
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let noise = 1.0 + 0.3 * ((state >> 33) as f32 / (1u64 << 31) as f32 - 0.5);
                colour.map(|c| c * noise)
            })
            .collect();
        (LinearImage { width: w as u32, height: h as u32, pixels }, parts)
    }

    /// The mask's mean weight over the pixels of `part`.
    fn mean_weight(mask: &HairMask, parts: &[Part], part: Part) -> f32 {
        let (sum, n) = parts
            .iter()
            .enumerate()
            .filter(|(_, p)| **p == part)
            .fold((0.0, 0usize), |(s, n), (i, _)| (s + mask.at((i % 400) as f32, (i / 400) as f32).0, n + 1));
        sum / n as f32
    }

    #[test]
    fn the_greying_curve_is_half_grey_at_its_age_and_compounds() {
        let curve = GreyingCurve::default();
        assert!((curve.grey_share(curve.half_grey_age) - 0.5).abs() < 1e-6);
        assert!(curve.grey_share(30.0) < 0.05 && curve.grey_share(80.0) > 0.9);
        // Greying 40 → 55 and then 55 → 70 leaves as much coloured hair as 40 → 70.
        let coloured = |from: f32, to: f32| 1.0 - curve.greying_between(from, to);
        let stepwise = coloured(40.0, 55.0) * coloured(55.0, 70.0);
        assert!((stepwise - coloured(40.0, 70.0)).abs() < 1e-5, "{stepwise} vs {}", coloured(40.0, 70.0));
        assert_eq!(curve.greying_between(60.0, 40.0), 0.0);
        assert!(curve.check().is_ok());
        for bad in [
            GreyingCurve { spread_years: 0.0, ..curve },
            GreyingCurve { spread_years: f32::NAN, ..curve },
            GreyingCurve { half_grey_age: f32::NAN, ..curve },
            GreyingCurve { half_grey_age: 500.0, ..curve },
        ] {
            assert!(matches!(bad.check(), Err(AgeError::Invalid(_))), "{bad:?} passed");
        }
    }

    #[test]
    fn the_mask_finds_the_hair_and_not_the_skin_or_background() {
        let (photo, parts) = portrait(Some(HAIR), BACKGROUND);
        let mask = HairMask::find(&photo, &landmarks()).expect("the portrait shows hair");
        let (hair, skin, background) = (
            mean_weight(&mask, &parts, Part::Hair),
            mean_weight(&mask, &parts, Part::Skin),
            mean_weight(&mask, &parts, Part::Background),
        );
        assert!(hair > 0.7, "hair {hair}");
        assert!(skin < 0.03, "skin {skin}");
        assert!(background < 0.03, "background {background}");
    }

    #[test]
    fn greying_lightens_and_desaturates_the_hair_only() {
        let (photo, parts) = portrait(Some(HAIR), BACKGROUND);
        let mask = HairMask::find(&photo, &landmarks()).expect("the portrait shows hair");
        let mut greyed = photo.clone();
        mask.recolour(&mut greyed, mask.grey, 0.8, |_, _| [0.0; 2]);
        let mean = |image: &LinearImage, part: Part| {
            let chosen: Vec<[f32; 3]> =
                image.pixels.iter().zip(&parts).filter(|(_, p)| **p == part).map(|(c, _)| *c).collect();
            let n = chosen.len() as f32;
            chosen.iter().fold([0.0f32; 3], |s, c| [s[0] + c[0] / n, s[1] + c[1] / n, s[2] + c[2] / n])
        };
        let (before, after) = (mean(&photo, Part::Hair), mean(&greyed, Part::Hair));
        assert!(luminance(after) > 3.0 * luminance(before), "{before:?} → {after:?}");
        // Greyer: red over blue falls towards the grey's.
        assert!(after[0] / after[2] < 0.7 * before[0] / before[2], "{before:?} → {after:?}");
        // The background changes only in the mask's soft edge along the hair (σ 1.5 cells).
        let change = |part: Part| {
            let (sum, n) = photo
                .pixels
                .iter()
                .zip(&greyed.pixels)
                .zip(&parts)
                .filter(|(_, p)| **p == part)
                .fold((0.0f32, 0usize), |(s, n), ((a, b), _)| (s + (luminance(*a) - luminance(*b)).abs(), n + 1));
            sum / n as f32
        };
        let (hair, background) = (change(Part::Hair), change(Part::Background));
        assert!(background < 0.03 * hair, "background {background}, hair {hair}");
    }

    #[test]
    fn the_brows_colour_moves_little_when_a_cell_crosses_the_brows_reach() {
        // Brow cells of luminance 0.02…0.2 at 0…0.9 reach and one dark cell at the reach's
        // edge: a cut at the reach took it into the darkest quarter or left it out whole.
        let cells: Vec<([f32; 3], f32)> =
            (0..40).map(|i| ([0.02 + 0.0045 * i as f32; 3], 1.0 - 0.9 * (i % 10) as f32 / 9.0)).collect();
        let with_edge_cell = |weight: f32| {
            let mut samples = cells.clone();
            samples.push(([0.001; 3], weight));
            darkest_quarter_mean(samples, MIN_BROW_CELLS as f32).unwrap()[0]
        };
        let (inside, outside) = (with_edge_cell(0.02), with_edge_cell(0.0));
        assert!((inside / outside - 1.0).abs() < 0.02, "{inside} against {outside}");
        // The darkest quarter by weight: the mean of the four darkest of sixteen equal cells.
        let even: Vec<([f32; 3], f32)> = (0..16).map(|i| ([0.01 * (i + 1) as f32; 3], 1.0)).collect();
        assert!((darkest_quarter_mean(even.clone(), 6.0).unwrap()[0] - 0.025).abs() < 1e-6);
        assert!(darkest_quarter_mean(even[..5].to_vec(), 6.0).is_none(), "five cells are too few");
    }

    #[test]
    fn rejuvenation_gives_grey_hair_the_brows_colour() {
        const GREY_HAIR: [f32; 3] = [0.3, 0.29, 0.28];
        const BROWS: [f32; 3] = [0.04, 0.028, 0.02];
        let curve = GreyingCurve::default();
        let (photo, parts) = portrait_with_brows(Some(GREY_HAIR), BACKGROUND, Some(BROWS));
        let mask = HairMask::find(&photo, &landmarks()).expect("the portrait shows hair");
        assert!(mask.change(&curve, 65.0, 65.0).is_none());
        let (colour, share) = mask.change(&curve, 65.0, 30.0).expect("grey hair darkens");
        assert!((share - curve.colouring_between(65.0, 30.0)).abs() < 1e-6 && share > 0.9, "{share}");
        for k in 0..3 {
            assert!((colour[k] / BROWS[k] - 1.0).abs() < 0.1, "{colour:?} against the brows' {BROWS:?}");
        }
        let mut younger = photo.clone();
        mask.recolour(&mut younger, colour, share, |_, _| [0.0; 2]);
        let hair_luminance = |image: &LinearImage| {
            let (s, n) = image
                .pixels
                .iter()
                .zip(&parts)
                .filter(|(_, p)| **p == Part::Hair)
                .fold((0.0f32, 0usize), |(s, n), (c, _)| (s + luminance(*c), n + 1));
            s / n as f32
        };
        let (before, after) = (hair_luminance(&photo), hair_luminance(&younger));
        assert!(after < 0.4 * before, "hair luminance {before} → {after}");
        // Without dark brows the hair's former colour is unknown: rejuvenation leaves it.
        let (photo, _) = portrait(Some(GREY_HAIR), BACKGROUND);
        let mask = HairMask::find(&photo, &landmarks()).expect("the portrait shows hair");
        assert!(mask.change(&curve, 65.0, 30.0).is_none());
        assert!(mask.change(&curve, 30.0, 65.0).is_some());
    }

    #[test]
    fn a_bald_head_has_no_hair_to_grey() {
        let (photo, _) = portrait(None, BACKGROUND);
        assert!(HairMask::find(&photo, &landmarks()).is_none());
    }

    #[test]
    fn hair_like_the_background_is_left_alone() {
        // Dark hair before a dark wall of its colour: neither may grey.
        let (photo, parts) = portrait(Some(HAIR), HAIR);
        if let Some(mask) = HairMask::find(&photo, &landmarks()) {
            let background = mean_weight(&mask, &parts, Part::Background);
            assert!(background < 0.05, "background {background}");
        }
    }
}
