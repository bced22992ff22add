//! Plane geometry: the even-odd point-in-polygon test (the ICT importer's lips outline,
//! the donors' beard zone in UV, the face's skin between the landmarks,
//! [`crate::details::contrast`]) and the distance to a segment (the hair's brows).

use rayon::prelude::*;

/// Whether `p` lies inside `polygon`, by the even-odd rule on the first two coordinates
/// of its vertices ((x, y) of a 3D outline projected on the image plane, or a UV point).
pub fn inside_polygon<P: AsRef<[f32]>>(p: [f32; 2], polygon: &[P]) -> bool {
    let mut inside = false;
    for (i, a) in polygon.iter().enumerate() {
        let b = polygon[(i + 1) % polygon.len()].as_ref();
        if crossing(a.as_ref(), b, p[1]).is_some_and(|x| p[0] < x) {
            inside = !inside;
        }
    }
    inside
}

/// The distance from `p` to the segment `a`–`b`.
pub fn distance_to_segment(p: [f32; 2], a: [f32; 2], b: [f32; 2]) -> f32 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy).max(1e-12)).clamp(0.0, 1.0);
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

/// Where the edge `a`–`b` crosses the line at height `y`, if it does (one end strictly
/// above, the other not): the rule both the point test and the row fill use.
fn crossing(a: &[f32], b: &[f32], y: f32) -> Option<f32> {
    ((a[1] > y) != (b[1] > y)).then(|| a[0] + (y - a[1]) / (b[1] - a[1]) * (b[0] - a[0]))
}

/// Pixels of a `width × height` grid whose centre lies inside `polygon` (pixel
/// coordinates, pixel `(x, y)` centred at `(x + ½, y + ½)`), row by row.
pub fn polygon_mask(polygon: &[[f32; 2]], width: usize, height: usize) -> Vec<bool> {
    let mut mask = vec![false; width * height];
    mask.par_chunks_mut(width.max(1)).enumerate().for_each(|(y, row)| {
        // The row's crossings, as `inside_polygon` computes them for its centre line: a
        // pixel is inside where an odd number of them lie right of its centre. One pass
        // per row instead of one test per pixel and edge (12-MP faces).
        let py = y as f32 + 0.5;
        let mut crossings: Vec<f32> =
            (0..polygon.len()).filter_map(|i| crossing(&polygon[i], &polygon[(i + 1) % polygon.len()], py)).collect();
        crossings.sort_by(f32::total_cmp);
        let mut left = 0;
        for (x, inside) in row.iter_mut().enumerate() {
            let px = x as f32 + 0.5;
            while left < crossings.len() && crossings[left] <= px {
                left += 1;
            }
            *inside = (crossings.len() - left) % 2 == 1;
        }
    });
    mask
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_square_holds_its_centre_and_not_its_outside() {
        let square = [[0.0f32, 0.0, 5.0], [2.0, 0.0, 5.0], [2.0, 2.0, 5.0], [0.0, 2.0, 5.0]];
        assert!(inside_polygon([1.0, 1.0], &square));
        assert!(!inside_polygon([3.0, 1.0], &square));
        assert!(!inside_polygon([1.0, -0.5], &square));
        // A concave outline: the notch is outside.
        let notched = [[0.0f32, 0.0], [4.0, 0.0], [4.0, 4.0], [2.0, 1.0], [0.0, 4.0]];
        assert!(inside_polygon([1.0, 0.5], &notched));
        assert!(!inside_polygon([2.0, 3.0], &notched));
    }

    #[test]
    fn the_mask_is_the_per_pixel_test() {
        // A concave, self-touching outline with vertices on pixel centres and edges.
        let outline = [[1.5f32, 0.5], [17.0, 2.0], [9.5, 6.5], [18.5, 13.5], [3.0, 14.0], [9.5, 6.5], [0.2, 8.0]];
        let (w, h) = (21, 16);
        let mask = polygon_mask(&outline, w, h);
        let expected: Vec<bool> =
            (0..w * h).map(|i| inside_polygon([(i % w) as f32 + 0.5, (i / w) as f32 + 0.5], &outline)).collect();
        assert_eq!(mask, expected);
        assert!(mask.iter().filter(|&&m| m).count() > 60, "the outline covers part of the grid");
    }
}
