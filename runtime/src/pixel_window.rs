//! A rectangle of a photo's pixels. Per target age the change is computed on the face's
//! window only: in a large portrait the face is a small part of the photo, and buffers
//! the size of the whole photo cost most of the memory.

use faceage_formats::image::LinearImage;

/// The pixels `[x0, x0 + w) × [y0, y0 + h)` of a photo.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PixelWindow {
    pub x0: usize,
    pub y0: usize,
    pub w: usize,
    pub h: usize,
}

/// The box of some points: their lowest and their highest x and y.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PointBox {
    pub lo: [f32; 2],
    pub hi: [f32; 2],
}

impl PointBox {
    pub fn of(points: &[[f32; 2]]) -> Self {
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in points {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        Self { lo, hi }
    }

    /// The longer of the box's width and height: the face's size in the photo when the
    /// points are its landmarks.
    pub fn larger_side(&self) -> f32 {
        (self.hi[0] - self.lo[0]).max(self.hi[1] - self.lo[1])
    }

    pub fn centre(&self) -> [f32; 2] {
        [(self.lo[0] + self.hi[0]) * 0.5, (self.lo[1] + self.hi[1]) * 0.5]
    }
}

impl PixelWindow {
    /// The box of `points` grown by `share` of its larger side on each side, clipped to a
    /// `w × h` photo.
    pub fn around_points(points: &[[f32; 2]], share: f32, w: usize, h: usize) -> Self {
        let b = PointBox::of(points);
        let grow = share * b.larger_side();
        Self::clipped(b.lo[0] - grow, b.lo[1] - grow, b.hi[0] + grow, b.hi[1] + grow, w, h)
    }

    /// All of a `w × h` photo.
    pub fn whole(w: usize, h: usize) -> Self {
        Self { x0: 0, y0: 0, w, h }
    }

    /// The bounding box of the `inside` pixels of a `w × h` photo grown by `pad`, clipped.
    pub fn around(inside: impl Iterator<Item = bool>, w: usize, h: usize, pad: usize) -> Option<Self> {
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for (i, _) in inside.enumerate().filter(|(_, v)| *v) {
            let (x, y) = (i % w.max(1), i / w.max(1));
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        (x0 <= x1 && y0 <= y1).then(|| {
            Self::clipped(
                x0 as f32 - pad as f32,
                y0 as f32 - pad as f32,
                (x1 + pad) as f32 + 1.0,
                (y1 + pad) as f32 + 1.0,
                w,
                h,
            )
        })
    }

    /// `[x0, x1) × [y0, y1)` clipped to a `w × h` photo.
    pub fn clipped(x0: f32, y0: f32, x1: f32, y1: f32, w: usize, h: usize) -> Self {
        let clamp = |v: f32, n: usize| (v.max(0.0) as usize).min(n);
        let (x0, y0) = (clamp(x0, w), clamp(y0, h));
        let (x1, y1) = (clamp(x1.ceil(), w).max(x0), clamp(y1.ceil(), h).max(y0));
        Self { x0, y0, w: x1 - x0, h: y1 - y0 }
    }

    /// The part of this window inside a `w × h` photo.
    pub fn within(&self, w: usize, h: usize) -> Self {
        let (x0, y0) = (self.x0.min(w), self.y0.min(h));
        let (x1, y1) = ((self.x0 + self.w).min(w), (self.y0 + self.h).min(h));
        Self { x0, y0, w: x1 - x0, h: y1 - y0 }
    }

    /// The photo's pixel `(x, y)` at index `j` of the window (row by row).
    pub fn pixel(&self, j: usize) -> (usize, usize) {
        let w = self.w.max(1);
        (self.x0 + j % w, self.y0 + j / w)
    }

    /// The index, in a photo `width` pixels wide, of the window's pixel `j`.
    pub fn photo_index(&self, j: usize, width: usize) -> usize {
        let (x, y) = self.pixel(j);
        y * width + x
    }

    pub fn len(&self) -> usize {
        self.w * self.h
    }

    pub fn contains(&self, x: usize, y: usize) -> bool {
        (self.x0..self.x0 + self.w).contains(&x) && (self.y0..self.y0 + self.h).contains(&y)
    }

    /// The window's pixels of `image` (an image of the photo the window is of).
    pub fn crop(&self, image: &LinearImage) -> LinearImage {
        let pixels = self.crop_values(&image.pixels, image.width as usize);
        LinearImage { width: self.w as u32, height: self.h as u32, pixels }
    }

    /// Writes `part`, this window's pixels (as [`PixelWindow::crop`] gives them), back into
    /// `image`.
    pub fn paste(&self, part: &LinearImage, image: &mut LinearImage) {
        self.paste_values(&part.pixels, &mut image.pixels, image.width as usize);
    }

    /// The window's values of a row-major grid `width` values wide.
    pub fn crop_values<T: Copy>(&self, values: &[T], width: usize) -> Vec<T> {
        let mut part = Vec::with_capacity(self.len());
        for y in self.y0..self.y0 + self.h {
            part.extend_from_slice(&values[y * width + self.x0..y * width + self.x0 + self.w]);
        }
        part
    }

    /// Writes `part`, this window's values (as [`PixelWindow::crop_values`] gives them),
    /// back into the grid `values`, `width` values wide.
    pub fn paste_values<T: Copy>(&self, part: &[T], values: &mut [T], width: usize) {
        for (row, y) in part.chunks_exact(self.w.max(1)).zip(self.y0..self.y0 + self.h) {
            values[y * width + self.x0..y * width + self.x0 + self.w].copy_from_slice(row);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cropped_window_pastes_back_where_it_came_from() {
        let pixels = (0..7 * 5).map(|i| [i as f32, 0.0, 1.0]).collect();
        let image = LinearImage { width: 7, height: 5, pixels };
        let window = PixelWindow { x0: 2, y0: 1, w: 4, h: 3 };
        let mut part = window.crop(&image);
        assert_eq!((part.width, part.height), (4, 3));
        assert_eq!(part.pixels[0][0], 9.0, "the window's first pixel is (2, 1)");
        assert_eq!(part.pixels[11][0], 26.0, "and its last (5, 3)");
        part.pixels.iter_mut().for_each(|p| p[1] = 1.0);
        let mut pasted = image.clone();
        window.paste(&part, &mut pasted);
        for (i, p) in pasted.pixels.iter().enumerate() {
            let inside = window.contains(i % 7, i / 7);
            assert_eq!(p[1], if inside { 1.0 } else { 0.0 }, "pixel {i}");
            assert_eq!(p[0], i as f32, "pixel {i} moved");
        }
    }

    #[test]
    fn around_grows_the_box_and_clips_it_to_the_photo() {
        let inside = |x: usize, y: usize| (3..5).contains(&x) && (1..3).contains(&y);
        let mask = (0..10 * 6).map(|i| inside(i % 10, i / 10));
        let window = PixelWindow::around(mask, 10, 6, 2).unwrap();
        assert_eq!(window, PixelWindow { x0: 1, y0: 0, w: 6, h: 5 });
        assert!(PixelWindow::around(std::iter::repeat_n(false, 60), 10, 6, 2).is_none());
    }

    #[test]
    fn within_keeps_the_part_inside_the_photo() {
        let window = PixelWindow { x0: 3, y0: 2, w: 10, h: 2 };
        assert_eq!(window.within(8, 6), PixelWindow { x0: 3, y0: 2, w: 5, h: 2 });
        assert_eq!(window.within(2, 6), PixelWindow { x0: 2, y0: 2, w: 0, h: 2 }, "outside: empty");
    }
}
