//! Detection of spectacles in a photo from its 68 landmarks. A donor wearing glasses
//! passes its frames on as "skin detail": on FG-NET, where most of the oldest training
//! subjects wear them, every face aged past 60 got thin dark rings round the eyes and a
//! bar across the nose. The typical-colour test of `photos` removes the broad part of a
//! frame but not its thin edges, which is what the detail transfer carries.
//!
//! A frame is a thin line where skin has none: across the nose bridge, under each eye
//! (the lower rim) and beside each eye (the lens's outer side). At each of these five
//! places the luminance is averaged along the line's expected direction, and the
//! strongest thin-line response of that profile is taken relative to its mean. Skin
//! detail (a wrinkle under one eye, the edge of the face beside another) lights one or
//! two places; a frame lights most of them, so the measure is the median of the five.

/// Photos whose frame measure exceeds this are taken as wearing glasses. On FG-NET's
/// adults every photo above 0.35 wears them; between 0.24 and 0.35 half do (eye bags,
/// fringes and print grain also reach there), and blurred rimless glasses fall below.
pub const DEFAULT_LIMIT: f32 = 0.35;

/// Thin-line response of a profile: the largest `|p(i) − (p(i−s) + p(i+s))/2|`,
/// relative to the profile's mean (so it does not depend on exposure).
fn line_response(profile: &[f32], s: usize) -> Option<f32> {
    if profile.len() <= 2 * s {
        return None;
    }
    let mean = profile.iter().sum::<f32>() / profile.len() as f32;
    let strongest = (s..profile.len() - s)
        .map(|i| (profile[i] - 0.5 * (profile[i - s] + profile[i + s])).abs())
        .fold(0.0f32, f32::max);
    Some(strongest / mean.max(1e-3))
}

/// Luminance of a row-major image, read over boxes in pixel coordinates.
struct Luma<'a> {
    values: &'a [f32],
    width: usize,
    height: usize,
}

impl Luma<'_> {
    /// Integer box `[x0, x1) × [y0, y1)` clamped to the image; `None` when empty.
    fn clamp(&self, x: (f32, f32), y: (f32, f32)) -> Option<(usize, usize, usize, usize)> {
        let side = |a: f32, b: f32, size: usize| {
            let lo = a.round().clamp(0.0, size as f32) as usize;
            let hi = b.round().clamp(0.0, size as f32) as usize;
            (lo < hi).then_some((lo, hi))
        };
        let (x0, x1) = side(x.0, x.1, self.width)?;
        let (y0, y1) = side(y.0, y.1, self.height)?;
        Some((x0, x1, y0, y1))
    }

    /// Mean of each row of the box: the profile across horizontal lines.
    fn rows(&self, x: (f32, f32), y: (f32, f32)) -> Vec<f32> {
        let Some((x0, x1, y0, y1)) = self.clamp(x, y) else { return vec![] };
        (y0..y1)
            .map(|r| self.values[r * self.width + x0..r * self.width + x1].iter().sum::<f32>() / (x1 - x0) as f32)
            .collect()
    }

    /// Mean of each column of the box: the profile across vertical lines.
    fn columns(&self, x: (f32, f32), y: (f32, f32)) -> Vec<f32> {
        let Some((x0, x1, y0, y1)) = self.clamp(x, y) else { return vec![] };
        (x0..x1).map(|c| (y0..y1).map(|r| self.values[r * self.width + c]).sum::<f32>() / (y1 - y0) as f32).collect()
    }
}

/// The frame measure (see the module doc) of the luminance `luma` (row-major,
/// `width × height`, linear) with iBUG 68-point `landmarks`. `None` when there are not 68
/// landmarks, the image does not hold them or the eyes are too close to measure.
pub fn frame_measure(luma: &[f32], width: usize, height: usize, landmarks: &[[f32; 2]]) -> Option<f32> {
    if landmarks.len() != 68 || luma.len() != width * height {
        return None;
    }
    let p = |i: usize| landmarks[i];
    let centre = |r: std::ops::Range<usize>| {
        let n = r.len() as f32;
        r.fold([0.0, 0.0], |c, i| [c[0] + p(i)[0] / n, c[1] + p(i)[1] / n])
    };
    let (left, right) = (centre(36..42), centre(42..48));
    let d = ((right[0] - left[0]).powi(2) + (right[1] - left[1]).powi(2)).sqrt();
    if d.is_nan() || d < 20.0 {
        return None;
    }
    let image = Luma { values: luma, width, height };
    let s = ((0.05 * d).round() as usize).max(2);
    // Across the nose bridge, between the inner eye corners (39, 42), from just below the
    // brows' inner ends (21, 22) to the nose (29).
    let inner = p(42)[0] - p(39)[0];
    let brow = p(21)[1].min(p(22)[1]);
    let bridge = image.rows((p(39)[0] + 0.25 * inner, p(42)[0] - 0.25 * inner), (brow + 0.05 * d, p(29)[1]));
    // Under each eye, over the middle 70 % of its width.
    let lower = |eye: [f32; 2], a: usize, b: usize| {
        let w = p(b)[0] - p(a)[0];
        image.rows((p(a)[0] + 0.15 * w, p(b)[0] - 0.15 * w), (eye[1] + 0.15 * d, eye[1] + 0.6 * d))
    };
    // Beside each eye's outer corner (36, 45).
    let band = |eye: [f32; 2]| (eye[1] - 0.12 * d, eye[1] + 0.12 * d);
    let profiles = [
        bridge,
        lower(left, 36, 39),
        lower(right, 42, 45),
        image.columns((p(36)[0] - 0.45 * d, p(36)[0] + 0.02 * d), band(left)),
        image.columns((p(45)[0] - 0.02 * d, p(45)[0] + 0.45 * d), band(right)),
    ];
    let mut responses: Vec<f32> = profiles.iter().map(|pr| line_response(pr, s).unwrap_or(0.0)).collect();
    responses.sort_by(f32::total_cmp);
    Some(responses[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 240;
    const H: usize = 240;

    /// Landmarks of a frontal face whose eyes are 80 px apart at y = 100 (only the points
    /// the measure reads are placed with care; the rest sit at the face's centre).
    fn landmarks() -> Vec<[f32; 2]> {
        let mut l = vec![[120.0, 130.0]; 68];
        let eye = |cx: f32| {
            [
                [cx - 18.0, 100.0],
                [cx - 9.0, 95.0],
                [cx + 9.0, 95.0],
                [cx + 18.0, 100.0],
                [cx + 9.0, 105.0],
                [cx - 9.0, 105.0],
            ]
        };
        l[36..42].copy_from_slice(&eye(80.0));
        l[42..48].copy_from_slice(&eye(160.0));
        l[21] = [105.0, 80.0];
        l[22] = [135.0, 80.0];
        l[29] = [120.0, 140.0];
        l
    }

    /// Smooth skin: a broad shading gradient, a soft shadow under the brows and one
    /// wrinkle under the left eye.
    fn skin() -> Vec<f32> {
        (0..W * H)
            .map(|i| {
                let (x, y) = ((i % W) as f32, (i / W) as f32);
                let shadow = 0.1 * (-((y - 85.0) / 8.0).powi(2)).exp();
                let wrinkle = if (x - 80.0).abs() < 15.0 && (y - 120.0).abs() < 1.0 { 0.1 } else { 0.0 };
                0.4 + 0.001 * x - 0.0005 * y - shadow - wrinkle
            })
            .collect()
    }

    /// Draws rectangular frames 2 px wide round both eyes and a bridge between them.
    fn with_glasses(luma: &[f32], darkness: f32) -> Vec<f32> {
        let on_frame = |x: f32, y: f32| {
            let rim = |cx: f32| {
                let (dx, dy) = ((x - cx).abs(), (y - 102.0).abs());
                (dx <= 34.0 && dy <= 24.0) && (dx > 32.0 || dy > 22.0)
            };
            let bridge = (114.0..=126.0).contains(&x) && (94.0..96.0).contains(&y);
            rim(80.0) || rim(160.0) || bridge
        };
        luma.iter()
            .enumerate()
            .map(|(i, &v)| if on_frame((i % W) as f32, (i / W) as f32) { v - darkness } else { v })
            .collect()
    }

    #[test]
    fn frames_are_found_and_skin_is_not() {
        let clean = frame_measure(&skin(), W, H, &landmarks()).unwrap();
        assert!(clean < 0.5 * DEFAULT_LIMIT, "clean skin measures {clean}");
        let glasses = frame_measure(&with_glasses(&skin(), 0.25), W, H, &landmarks()).unwrap();
        assert!(glasses > DEFAULT_LIMIT, "dark frames measure {glasses}");
        // Faint frames measure less than dark ones: the measure grows with the contrast.
        let faint = frame_measure(&with_glasses(&skin(), 0.05), W, H, &landmarks()).unwrap();
        assert!(clean < faint && faint < glasses, "clean {clean}, faint {faint}, dark {glasses}");
    }

    #[test]
    fn too_few_landmarks_or_a_tiny_face_have_no_measure() {
        assert_eq!(frame_measure(&skin(), W, H, &landmarks()[..60]), None);
        let tiny: Vec<[f32; 2]> = landmarks().iter().map(|p| [p[0] * 0.1, p[1] * 0.1]).collect();
        assert_eq!(frame_measure(&skin(), W, H, &tiny), None);
    }
}
