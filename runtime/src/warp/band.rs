//! The warp band: the Laplace extension reaches every pixel of its solve window (the
//! photo, or a box one face size round the face), decaying only slowly away from the
//! face, so a jaw that sags moves the far background by fractions of a pixel and
//! resamples it. Fading the extended field to exactly zero beyond a band around the face
//! leaves the background untouched, and the fade is smooth, so the warp stays smooth and
//! invertible.

/// Per pixel, the weight of the warp field: 1 within `inner_px` of a `known` pixel,
/// 0 beyond `outer_px`, a smoothstep between (distances by a 3-4 chamfer transform).
pub fn band_weights(known: &[bool], width: u32, height: u32, inner_px: f32, outer_px: f32) -> Vec<f32> {
    let distance = chamfer_distance(known, width as usize, height as usize);
    let span = (outer_px - inner_px).max(1e-3);
    distance
        .iter()
        .map(|&d| {
            let t = ((d - inner_px) / span).clamp(0.0, 1.0);
            1.0 - t * t * (3.0 - 2.0 * t)
        })
        .collect()
}

/// Approximate Euclidean distance (pixels) to the nearest `known` pixel: two raster
/// passes with weights 3 (edge) and 4 (diagonal), divided by 3 (error ≤ 8 %).
fn chamfer_distance(known: &[bool], w: usize, h: usize) -> Vec<f32> {
    const FAR: u32 = u32::MAX / 2;
    let mut d: Vec<u32> = known.iter().map(|&k| if k { 0 } else { FAR }).collect();
    let forward = [(-1i64, 0i64, 3u32), (-1, -1, 4), (0, -1, 3), (1, -1, 4)];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            relax(&mut d, w, h, x, y, &forward);
        }
    }
    let backward = [(1i64, 0i64, 3u32), (1, 1, 4), (0, 1, 3), (-1, 1, 4)];
    for y in (0..h as i64).rev() {
        for x in (0..w as i64).rev() {
            relax(&mut d, w, h, x, y, &backward);
        }
    }
    d.iter().map(|&v| v as f32 / 3.0).collect()
}

fn relax(d: &mut [u32], w: usize, h: usize, x: i64, y: i64, neighbours: &[(i64, i64, u32)]) {
    let i = y as usize * w + x as usize;
    for &(dx, dy, cost) in neighbours {
        let (xx, yy) = (x + dx, y + dy);
        if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
            let candidate = d[yy as usize * w + xx as usize] + cost;
            if candidate < d[i] {
                d[i] = candidate;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_one_near_the_face_zero_far_away_and_fall_monotonically() {
        let (w, h) = (101u32, 41u32);
        // The "face": the single column x = 10.
        let known: Vec<bool> = (0..w * h).map(|i| i % w == 10).collect();
        let weights = band_weights(&known, w, h, 20.0, 60.0);
        let row: Vec<f32> = (0..w as usize).map(|x| weights[20 * w as usize + x]).collect();
        assert_eq!(row[10], 1.0);
        assert_eq!(row[30], 1.0, "inside the inner band");
        assert_eq!(row[71], 0.0, "beyond the outer band");
        assert!(row[50] > 0.2 && row[50] < 0.8, "half way: {}", row[50]);
        assert!(row[10..].windows(2).all(|p| p[1] <= p[0]), "not monotone: {row:?}");
    }
}
