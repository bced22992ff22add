//! Z-buffer triangle rasterizer, parallel over horizontal bands of the image.

use rayon::prelude::*;

use crate::pixel_window::PixelWindow;

/// Marks a pixel that no triangle covers.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Per-pixel visibility: the nearest triangle and its perspective-correct barycentrics,
/// over a `width × height` window of the image whose top-left pixel is (`x0`, `y0`) (0, 0
/// from [`rasterize`]). Pixel indices `i` count within the window, row by row.
#[derive(Clone, Debug)]
pub struct Raster {
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    /// Camera depth of the nearest surface, `f32::INFINITY` where empty.
    pub depth: Vec<f32>,
    /// Index of the nearest triangle, [`NO_TRIANGLE`] where empty.
    pub triangle: Vec<u32>,
    /// Barycentric weights of the triangle's three corners (sum to 1).
    pub bary: Vec<[f32; 3]>,
}

impl Raster {
    /// A raster of no pixels.
    pub fn empty() -> Self {
        Self { x0: 0, y0: 0, width: 0, height: 0, depth: Vec::new(), triangle: Vec::new(), bary: Vec::new() }
    }

    #[inline]
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    /// The index of the image's pixel (`x`, `y`) in the window; `None` outside it.
    #[inline]
    pub fn pixel_index(&self, x: u32, y: u32) -> Option<usize> {
        let (x, y) = (x.checked_sub(self.x0)?, y.checked_sub(self.y0)?);
        (x < self.width && y < self.height).then(|| self.index(x, y))
    }

    /// The window of the image the raster covers.
    pub(crate) fn window(&self) -> PixelWindow {
        PixelWindow { x0: self.x0 as usize, y0: self.y0 as usize, w: self.width as usize, h: self.height as usize }
    }

    /// The index, in an image `image_width` pixels wide, of the window's pixel `i`.
    #[inline]
    pub fn image_index(&self, i: usize, image_width: u32) -> usize {
        self.window().photo_index(i, image_width as usize)
    }

    /// True where a triangle covers the pixel.
    #[inline]
    pub fn covered(&self, i: usize) -> bool {
        self.triangle[i] != NO_TRIANGLE
    }

    /// Interpolates per-corner values of the triangle at pixel `i` (None where empty).
    #[inline]
    pub fn interpolate<const N: usize>(
        &self,
        i: usize,
        triangles: &[[u32; 3]],
        values: &[[f32; N]],
    ) -> Option<[f32; N]> {
        let t = self.triangle[i];
        if t == NO_TRIANGLE {
            return None;
        }
        let corners = triangles[t as usize];
        let w = self.bary[i];
        let mut out = [0.0f32; N];
        for (c, &wc) in corners.iter().zip(w.iter()) {
            let v = &values[*c as usize];
            for k in 0..N {
                out[k] += wc * v[k];
            }
        }
        Some(out)
    }
}

const BAND_ROWS: u32 = 32;

/// Rasterizes triangles given in screen space `[x, y, depth]` (pixel units, depth > 0
/// in front of the camera). With `cull_back_faces`, triangles that appear clockwise on
/// screen are skipped: meshes are wound counter-clockwise seen from outside, so those
/// face away from the camera.
pub fn rasterize(
    screen: &[[f32; 3]],
    triangles: &[[u32; 3]],
    width: u32,
    height: u32,
    cull_back_faces: bool,
) -> Raster {
    rasterize_in(screen, triangles, PixelWindow::whole(width as usize, height as usize), cull_back_faces)
}

/// [`rasterize`] within `window` of the image only: the same triangles, depths and
/// barycentrics at each of its pixels, to the bit.
pub(crate) fn rasterize_in(
    screen: &[[f32; 3]],
    triangles: &[[u32; 3]],
    window: PixelWindow,
    cull_back_faces: bool,
) -> Raster {
    let (x0, y0, width, height) = (window.x0 as u32, window.y0 as u32, window.w as u32, window.h as u32);
    let n = window.len();
    if n == 0 {
        return Raster { x0, y0, width, height, depth: Vec::new(), triangle: Vec::new(), bary: Vec::new() };
    }
    let mut depth = vec![f32::INFINITY; n];
    let mut triangle = vec![NO_TRIANGLE; n];
    let mut bary = vec![[0.0f32; 3]; n];

    // Screen-space bounding rows of each triangle, to skip it quickly in other bands.
    let spans: Vec<(f32, f32)> = triangles
        .iter()
        .map(|t| {
            let ys = t.map(|i| screen[i as usize][1]);
            (ys[0].min(ys[1]).min(ys[2]), ys[0].max(ys[1]).max(ys[2]))
        })
        .collect();

    let band_len = BAND_ROWS as usize * width as usize;
    depth
        .par_chunks_mut(band_len)
        .zip(triangle.par_chunks_mut(band_len))
        .zip(bary.par_chunks_mut(band_len))
        .enumerate()
        .for_each(|(band, ((depth, tri), bary))| {
            let y_start = y0 + band as u32 * BAND_ROWS;
            let y_end = (y_start + BAND_ROWS).min(y0 + height);
            for (t_index, t) in triangles.iter().enumerate() {
                let (lo, hi) = spans[t_index];
                if hi < y_start as f32 || lo > y_end as f32 {
                    continue;
                }
                let corners = t.map(|i| screen[i as usize]);
                let columns = (x0, x0 + width);
                raster_triangle(corners, t_index as u32, columns, y_start, y_end, cull_back_faces, depth, tri, bary);
            }
        });
    Raster { x0, y0, width, height, depth, triangle, bary }
}

/// The box `[x0, y0, x1, y1)` (pixels) of what [`rasterize`] draws of `triangles` at
/// `screen` into a `w × h` image; `None` when it draws nothing there.
pub(crate) fn drawn_box<'t>(
    screen: &[[f32; 3]],
    triangles: impl Iterator<Item = &'t [u32; 3]>,
    w: usize,
    h: usize,
) -> Option<[f32; 4]> {
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for t in triangles {
        let c = t.map(|i| screen[i as usize]);
        if c.iter().any(|p| p[2].is_nan() || p[2] <= 0.0 || !p[0].is_finite() || !p[1].is_finite()) {
            continue; // the rasterizer skips it
        }
        // The pixels the rasterizer visits for it, clipped to the image.
        let left = c[0][0].min(c[1][0]).min(c[2][0]).floor().max(0.0);
        let right = c[0][0].max(c[1][0]).max(c[2][0]).ceil().min(w as f32 - 1.0);
        let top = c[0][1].min(c[1][1]).min(c[2][1]).floor().max(0.0);
        let bottom = c[0][1].max(c[1][1]).max(c[2][1]).ceil().min(h as f32 - 1.0);
        if left <= right && top <= bottom {
            (x0, y0, x1, y1) = (x0.min(left), y0.min(top), x1.max(right + 1.0), y1.max(bottom + 1.0));
        }
    }
    (x0 < x1).then_some([x0, y0, x1, y1])
}

/// [`rasterize`] on the box of what the triangles draw in a `w × h` image and a pixel
/// round it: the same pixels to the bit (every pixel beyond is empty), at the cost of the
/// face's part of a large photo.
pub(crate) fn rasterize_drawn(screen: &[[f32; 3]], triangles: &[[u32; 3]], w: u32, h: u32, cull: bool) -> Raster {
    let (w, h) = (w as usize, h as usize);
    let window = drawn_box(screen, triangles.iter(), w, h)
        .map_or(PixelWindow { x0: 0, y0: 0, w: 0, h: 0 }, |[x0, y0, x1, y1]| {
            PixelWindow::clipped(x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0, w, h)
        });
    rasterize_in(screen, triangles, window, cull)
}

/// Rasterizes a mesh's UV layout into a `width × height` texture: which triangle covers
/// each texel and where. `uvs` are in `[0, 1]²` with v = 0 at the top row.
pub fn rasterize_uv(uvs: &[[f32; 2]], uv_triangles: &[[u32; 3]], width: u32, height: u32) -> Raster {
    let screen: Vec<[f32; 3]> = uvs.iter().map(|uv| [uv[0] * width as f32, uv[1] * height as f32, 1.0]).collect();
    rasterize(&screen, uv_triangles, width, height, false)
}

#[allow(clippy::too_many_arguments)]
/// Draws one triangle into the rows `y_start..y_end` and the `columns` (`x_start..x_end`)
/// of the image, held in `depth`, `tri` and `bary` from (`x_start`, `y_start`) on.
fn raster_triangle(
    c: [[f32; 3]; 3],
    t_index: u32,
    (x_start, x_end): (u32, u32),
    y_start: u32,
    y_end: u32,
    cull_back_faces: bool,
    depth: &mut [f32],
    tri: &mut [u32],
    bary: &mut [[f32; 3]],
) {
    if c.iter().any(|p| p[2].is_nan() || p[2] <= 0.0 || !p[0].is_finite() || !p[1].is_finite()) {
        return; // behind the camera or degenerate projection
    }
    let area = edge(c[0], c[1], c[2]);
    // Triangles counter-clockwise seen from outside appear counter-clockwise on screen,
    // which with y pointing down gives a negative edge area: those face the camera.
    if area == 0.0 || (cull_back_faces && area > 0.0) {
        return;
    }
    let min_x = c[0][0].min(c[1][0]).min(c[2][0]).floor().max(x_start as f32) as i64;
    let max_x = (c[0][0].max(c[1][0]).max(c[2][0]).ceil() as i64).min(x_end as i64 - 1);
    let min_y = (c[0][1].min(c[1][1]).min(c[2][1]).floor() as i64).max(y_start as i64);
    let max_y = (c[0][1].max(c[1][1]).max(c[2][1]).ceil() as i64).min(y_end as i64 - 1);
    if min_x > max_x || min_y > max_y {
        return;
    }
    let inv_area = 1.0 / area;
    let inv_z = [1.0 / c[0][2], 1.0 / c[1][2], 1.0 / c[2][2]];
    for y in min_y..=max_y {
        let py = y as f32 + 0.5;
        let row = (y as u32 - y_start) as usize * (x_end - x_start) as usize;
        for x in min_x..=max_x {
            let p = [x as f32 + 0.5, py, 0.0];
            // Screen-space barycentrics; the top-left rule is approximated by a small
            // tolerance so that shared edges leave no cracks.
            let w0 = edge(c[1], c[2], p) * inv_area;
            let w1 = edge(c[2], c[0], p) * inv_area;
            let w2 = 1.0 - w0 - w1;
            const EPS: f32 = -1e-6;
            if w0 < EPS || w1 < EPS || w2 < EPS {
                continue;
            }
            // Perspective-correct: interpolate 1/z linearly in screen space.
            let pz0 = w0 * inv_z[0];
            let pz1 = w1 * inv_z[1];
            let pz2 = w2 * inv_z[2];
            let sum = pz0 + pz1 + pz2;
            let z = 1.0 / sum;
            let i = row + (x as u32 - x_start) as usize;
            if z < depth[i] {
                depth[i] = z;
                tri[i] = t_index;
                bary[i] = [pz0 / sum, pz1 / sum, pz2 / sum];
            }
        }
    }
}

#[inline]
fn edge(a: [f32; 3], b: [f32; 3], p: [f32; 3]) -> f32 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn culling_keeps_triangles_wound_counter_clockwise_towards_the_camera() {
        // A model-space triangle counter-clockwise seen from +z (from the viewer).
        let camera = crate::render::Camera::frontal(10.0, 100.0, 64, 64);
        let front = camera.project_all(&[[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]]);
        let kept = rasterize(&front, &[[0, 1, 2]], 64, 64, true);
        assert!(kept.triangle.contains(&0), "a front-facing triangle was culled");
        let culled = rasterize(&front, &[[0, 2, 1]], 64, 64, true);
        assert!(culled.triangle.iter().all(|&t| t == NO_TRIANGLE), "a back-facing triangle was drawn");
    }

    #[test]
    fn nearer_triangle_wins_and_barycentrics_sum_to_one() {
        let screen =
            [[0.0, 0.0, 2.0], [16.0, 0.0, 2.0], [0.0, 16.0, 2.0], [0.0, 0.0, 1.0], [16.0, 0.0, 1.0], [0.0, 16.0, 1.0]];
        let tris = [[0, 1, 2], [3, 4, 5]];
        let r = rasterize(&screen, &tris, 16, 16, false);
        let i = r.index(2, 2);
        assert_eq!(r.triangle[i], 1);
        assert!((r.depth[i] - 1.0).abs() < 1e-6);
        let s: f32 = r.bary[i].iter().sum();
        assert!((s - 1.0).abs() < 1e-5);
        assert!(!r.covered(r.index(15, 15)));
    }

    #[test]
    fn a_window_holds_the_whole_rasters_pixels_to_the_bit() {
        // A fan of slanted triangles at several depths, partly outside the window.
        let screen: Vec<[f32; 3]> = (0..12)
            .map(|k| {
                let a = k as f32 * 0.57;
                [30.0 + 26.0 * a.cos(), 24.0 + 21.0 * a.sin(), 1.0 + 0.1 * k as f32]
            })
            .chain([[31.3, 23.7, 0.9]])
            .collect();
        let tris: Vec<[u32; 3]> = (0..12).map(|k| [12, k, (k + 1) % 12]).collect();
        let whole = rasterize(&screen, &tris, 61, 50, false);
        let window = PixelWindow { x0: 7, y0: 5, w: 33, h: 37 };
        let part = rasterize_in(&screen, &tris, window, false);
        assert_eq!((part.x0, part.y0, part.width, part.height), (7, 5, 33, 37));
        for y in 0..37u32 {
            for x in 0..33u32 {
                let (i, j) = (part.index(x, y), whole.index(x + 7, y + 5));
                assert_eq!(part.triangle[i], whole.triangle[j], "triangle at ({x}, {y})");
                assert_eq!(part.depth[i].to_bits(), whole.depth[j].to_bits(), "depth at ({x}, {y})");
                assert_eq!(part.bary[i].map(f32::to_bits), whole.bary[j].map(f32::to_bits), "barycentrics");
            }
        }
        assert!(part.triangle.iter().filter(|&&t| t != NO_TRIANGLE).count() > 500);
    }

    #[test]
    fn two_triangles_of_a_square_cover_it_without_cracks() {
        let screen = [[0.0, 0.0, 1.0], [40.0, 0.0, 1.0], [40.0, 40.0, 1.0], [0.0, 40.0, 1.0]];
        let r = rasterize(&screen, &[[0, 1, 2], [0, 2, 3]], 40, 40, false);
        assert!(r.triangle.iter().all(|&t| t != NO_TRIANGLE));
    }
}
