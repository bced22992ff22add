//! The grid on which the smooth change (shading and colour ratios) of a large photo is
//! computed: cells of `cell × cell` photo pixels, one per tuned pixel (the warp grid's
//! step), so a 24-megapixel portrait's face changes like a smaller copy of itself at a
//! 25th of the memory and work. With cells of one pixel (all of FG-NET) the grid is the
//! window itself and every value is the pixel's own, to the bit.

use crate::pixel_window::PixelWindow;
use faceage_formats::image::BilinearTaps;

/// Cells over a window of the photo, aligned to the photo's pixel grid (the result does
/// not depend on where the window starts).
pub(crate) struct ChangeCells {
    /// Side of a cell in pixels (at least 1).
    pub cell: usize,
    /// Cells across and down.
    pub w: usize,
    pub h: usize,
    /// Per cell: the mean weight of its pixels in the window.
    pub weight: Vec<f32>,
    /// Per cell: the window pixel at its centre (clamped into the window), where the
    /// change is sampled.
    pub centre: Vec<usize>,
    window: PixelWindow,
    /// The photo's cell column and row of the grid's first cell.
    first: (usize, usize),
}

impl ChangeCells {
    /// The cells of `window` for `weight` (one per window pixel).
    pub fn new(window: PixelWindow, cell: usize, weight: &[f32]) -> Self {
        let cell = cell.max(1);
        let first = (window.x0 / cell, window.y0 / cell);
        let w = (window.x0 + window.w).div_ceil(cell).saturating_sub(first.0);
        let h = (window.y0 + window.h).div_ceil(cell).saturating_sub(first.1);
        // The window pixels of cell (`cx`, `cy`) along one axis: from..to (exclusive).
        let span = |c: usize, start: usize, len: usize| {
            let from = (c * cell).max(start) - start;
            let to = ((c + 1) * cell).min(start + len) - start;
            (from, to)
        };
        // The window pixel at a cell's centre, or the nearest one in the window.
        let mid =
            |c: usize, start: usize, len: usize| ((c * cell + cell / 2).clamp(start, start + len.max(1) - 1)) - start;
        let mut cell_weight = vec![0.0f32; w * h];
        let mut centre = vec![0usize; w * h];
        for cy in 0..h {
            let (y_from, y_to) = span(first.1 + cy, window.y0, window.h);
            for cx in 0..w {
                let (x_from, x_to) = span(first.0 + cx, window.x0, window.w);
                let j = cy * w + cx;
                let count = (y_to - y_from) * (x_to - x_from);
                let sum: f32 = (y_from..y_to).flat_map(|y| &weight[y * window.w + x_from..y * window.w + x_to]).sum();
                cell_weight[j] = if count > 0 { sum / count as f32 } else { 0.0 };
                centre[j] = mid(first.1 + cy, window.y0, window.h) * window.w + mid(first.0 + cx, window.x0, window.w);
            }
        }
        Self { cell, w, h, weight: cell_weight, centre, window, first }
    }

    /// Cells in the grid.
    pub fn len(&self) -> usize {
        self.w * self.h
    }

    /// The value of the three per-cell `channels` at window pixel `i`: the cell's own with
    /// cells of one pixel, else bilinear between the cells' centres.
    pub fn at(&self, channels: &[Vec<f32>; 3], i: usize) -> [f32; 3] {
        if self.cell == 1 {
            return channels.each_ref().map(|c| c[i]);
        }
        // The photo's pixel, in cell units with each cell's centre pixel at its cell's middle (+ 0.5).
        let (x, y) = self.window.pixel(i);
        let (cell, middle) = (self.cell as f32, (self.cell / 2) as f32);
        let u = (x as f32 - middle) / cell + 0.5 - self.first.0 as f32;
        let v = (y as f32 - middle) / cell + 0.5 - self.first.1 as f32;
        let t = BilinearTaps::new(self.w as u32, self.h as u32, u, v);
        let read = |x: u32, y: u32| {
            let j = y as usize * self.w + x as usize;
            channels.each_ref().map(|c| c[j])
        };
        t.blend(read(t.x0, t.y0), read(t.x1, t.y0), read(t.x0, t.y1), read(t.x1, t.y1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_of_one_pixel_are_the_window_itself() {
        let window = PixelWindow { x0: 3, y0: 5, w: 7, h: 4 };
        let weight: Vec<f32> = (0..28).map(|i| (i as f32 * 0.37).sin().abs()).collect();
        let cells = ChangeCells::new(window, 1, &weight);
        assert_eq!((cells.w, cells.h), (7, 4));
        assert_eq!(
            cells.weight.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            weight.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(cells.centre, (0..28).collect::<Vec<_>>());
        let channels: [Vec<f32>; 3] = std::array::from_fn(|k| (0..28).map(|i| i as f32 + k as f32 * 0.5).collect());
        assert_eq!(cells.at(&channels, 9), [9.0, 9.5, 10.0]);
    }

    #[test]
    fn cells_follow_the_photo_grid_and_interpolate_a_ramp() {
        // A window starting mid-cell: its first cells are partial.
        let window = PixelWindow { x0: 7, y0: 2, w: 20, h: 13 };
        let cell = 4;
        let weight = vec![1.0f32; window.w * window.h];
        let cells = ChangeCells::new(window, cell, &weight);
        // Photo columns 7..27 touch cells 1..=6, rows 2..15 cells 0..=3.
        assert_eq!((cells.w, cells.h), (6, 4));
        assert!(cells.weight.iter().all(|&v| (v - 1.0).abs() < 1e-6));
        // A cell's centre pixel lies in its own cell of the photo grid.
        for (j, &c) in cells.centre.iter().enumerate() {
            let (x, y) = window.pixel(c);
            let (cx, cy) = (x / cell, y / cell);
            let (ex, ey) = (j % cells.w + 1, j / cells.w);
            assert_eq!((cx, cy), (ex, ey), "cell {j}");
        }
        // A ramp in x sampled at the cells' centres comes back as the ramp between the
        // centres (bilinear is exact on a ramp away from the clamped border cells).
        let ramp = |x_photo: usize| 0.1 * x_photo as f32;
        let channels: [Vec<f32>; 3] =
            std::array::from_fn(|_| cells.centre.iter().map(|&c| ramp(window.pixel(c).0)).collect());
        for x in 3..18 {
            let i = 6 * window.w + x;
            let got = cells.at(&channels, i)[0];
            let want = ramp(x + window.x0);
            assert!((got - want).abs() < 1e-4, "x {x}: {got} against {want}");
        }
    }

    #[test]
    fn a_cell_half_outside_the_weight_has_half_the_weight() {
        let window = PixelWindow { x0: 0, y0: 0, w: 8, h: 4 };
        let weight: Vec<f32> = (0..32).map(|i| if i % 8 < 6 { 1.0 } else { 0.0 }).collect();
        let cells = ChangeCells::new(window, 4, &weight);
        assert_eq!(cells.weight, vec![1.0, 0.5]);
    }
}
