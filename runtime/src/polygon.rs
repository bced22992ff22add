//! Even-odd point-in-polygon test: the ICT importer's lips outline, the donors' beard zone in UV,
//! the face's skin between the landmarks ([`crate::details::contrast`]).

/// Whether `p` lies inside `polygon`, by the even-odd rule on the first two coordinates
/// of its vertices ((x, y) of a 3D outline projected on the image plane, or a UV point).
pub fn inside_polygon<P: AsRef<[f32]>>(p: [f32; 2], polygon: &[P]) -> bool {
    let mut inside = false;
    for (i, a) in polygon.iter().enumerate() {
        let (a, b) = (a.as_ref(), polygon[(i + 1) % polygon.len()].as_ref());
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
    }
    inside
}

/// Pixels of a `width × height` grid whose centre lies inside `polygon` (pixel
/// coordinates, pixel `(x, y)` centred at `(x + ½, y + ½)`), row by row.
pub fn polygon_mask(polygon: &[[f32; 2]], width: usize, height: usize) -> Vec<bool> {
    (0..width * height).map(|i| inside_polygon([(i % width) as f32 + 0.5, (i / width) as f32 + 0.5], polygon)).collect()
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
}
