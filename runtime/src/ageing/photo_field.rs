//! The warp field of an ageing (thesis §3.3, eq 3.7): the fitted face's rendered 2D
//! motion on a grid of the photo's pixels (every pixel for faces up to twice the tuned
//! size, coarser cells on large photos), its folds released, extended over the photo by
//! the Laplace solve on a window round the face, faded out by the warp band, and read
//! back at any pixel of the photo for the warp.

use faceage_formats::image::LinearImage;
use rayon::prelude::*;

use super::AgeOptions;
use crate::blur::MaskedBlur;
use crate::distance::squared_distance_to;
use crate::pixel_window::PixelWindow;
use crate::render::{drawn_box, Raster, NO_TRIANGLE};
use crate::warp::{
    band_weights, extend_warp_field, sample_field, warp_by, warp_with_alpha_by, DisplacementField, SolveStats,
    WarpError,
};
use crate::AgeError;

/// Width of the fade of the rendered motion towards the image border, as a fraction of
/// the photo's larger side.
const BORDER_FADE: f32 = 0.05;

/// The fitted `raster` of the photo at the points of the warp grid with cells of about
/// `grid` pixels (see [`grid_points`]) round the `face` triangles at `screen` (see
/// [`face_triangles`](super::face_triangles)), as a raster whose pixels are those grid points (its origin counts
/// grid points): all [`rendered_displacement`] reads, which renders the face only. A
/// large photo keeps a twenty-fifth of its raster, one with a small face its face's box.
pub(super) fn warp_grid_samples<'t>(
    raster: &Raster,
    (photo_w, photo_h): (u32, u32),
    grid: usize,
    screen: &[[f32; 3]],
    face: impl Iterator<Item = &'t [u32; 3]>,
) -> Raster {
    let ((gw, sx), (gh, sy)) = (grid_points(photo_w, grid), grid_points(photo_h, grid));
    let Some([x0, y0, x1, y1]) = drawn_box(screen, face, photo_w as usize, photo_h as usize) else {
        return Raster::empty();
    };
    // The grid points whose pixels can lie in the box (a point's pixel is its position
    // rounded).
    let first = |p: f32, s: f32| ((p / s).floor() as usize).saturating_sub(1);
    let end = |p: f32, s: f32, n: u32| ((p / s).ceil() as usize + 2).min(n as usize);
    let (gx0, gy0) = (first(x0, sx), first(y0, sy));
    let (gx1, gy1) = (end(x1, sx, gw), end(y1, sy, gh));
    let (cols, rows) = (gx1.saturating_sub(gx0), gy1.saturating_sub(gy0));
    // The raster's index of a point's pixel; none beyond the raster's window, where the
    // photo is empty.
    let pixel = |j: usize| {
        let (gx, gy) = ((gx0 + j % cols.max(1)) as f32, (gy0 + j / cols.max(1)) as f32);
        raster.pixel_index((gx * sx).round() as u32, (gy * sy).round() as u32)
    };
    let points = 0..cols * rows;
    Raster {
        x0: gx0 as u32,
        y0: gy0 as u32,
        width: cols as u32,
        height: rows as u32,
        depth: points.clone().map(|j| pixel(j).map_or(f32::INFINITY, |i| raster.depth[i])).collect(),
        triangle: points.clone().map(|j| pixel(j).map_or(NO_TRIANGLE, |i| raster.triangle[i])).collect(),
        bary: points.map(|j| pixel(j).map_or([0.0; 3], |i| raster.bary[i])).collect(),
    }
}

/// The rendered 2D displacement (photo pixels) at every point of the warp grid (see
/// [`grid_points`]) the fitted face covers, from the fitted raster there (`grid_raster`,
/// see [`warp_grid_samples`]): where the surface point seen there lands after ageing (same
/// camera), minus where it is now. Only pixels of the face (`face` per vertex, see
/// [`face_indicator`](super::face_indicator)) are rendered; the rest of a head model (scalp, ears, neck) moves
/// with the Laplace extension.
pub(super) fn rendered_displacement(
    grid_raster: &Raster,
    (gw, gh): (u32, u32),
    triangles: &[[u32; 3]],
    (screen, aged_screen): (&[[f32; 3]], &[[f32; 3]]),
    face: &[[f32; 1]],
) -> (DisplacementField, Vec<bool>) {
    let motion: Vec<[f32; 2]> = screen.iter().zip(aged_screen).map(|(a, b)| [b[0] - a[0], b[1] - a[1]]).collect();
    let mut field = DisplacementField::zeros(gw, gh);
    let mut known = vec![false; field.len()];
    let (w, h) = (gw as usize, gh as usize);
    // Only the grid raster's points can be the face's; the rest stays zero and unknown.
    let points = grid_raster.window().within(w, h);
    let rendered: Vec<Option<[f32; 2]>> = (0..points.len())
        .into_par_iter()
        .map(|j| {
            let (gx, gy) = points.pixel(j);
            let i = grid_raster.pixel_index(gx as u32, gy as u32)?;
            if grid_raster.interpolate(i, triangles, face).is_none_or(|[f]| f < 0.5) {
                return None;
            }
            grid_raster.interpolate(i, triangles, &motion)
        })
        .collect();
    // The image border is the Laplace boundary (zero). A face (or neck) reaching it would
    // jump from its motion to zero within one pixel and tear the photo there, so the
    // rendered motion fades out over a margin along the border.
    let margin = (BORDER_FADE * w.max(h) as f32).max(1.0);
    for (j, motion) in rendered.iter().enumerate() {
        let Some([dx, dy]) = motion else { continue };
        let (x, y) = points.pixel(j);
        let i = y * w + x;
        let to_border = x.min(y).min(w - 1 - x).min(h - 1 - y) as f32;
        let fade = (to_border / margin).min(1.0);
        (field.dx[i], field.dy[i], known[i]) = (dx * fade, dy * fade, to_border > 0.0);
    }
    (field, known)
}

/// Rendered motion may change by at most this many pixels from one pixel to the next.
const MAX_MOTION_STEP_PX: f32 = 0.5;
/// Pixels this close to a larger step (and at least [`MIN_FOLD_RADIUS_PX`]) are released.
const FOLD_RADIUS_FRACTION: f32 = 0.03;
const MIN_FOLD_RADIUS_PX: f32 = 2.0;

/// Releases the rendered motion where it jumps: at a silhouette inside the face region
/// the front surface changes (the chin in front of the neck) and so does its motion; kept,
/// such a jump folds the photo into a visible seam along the jaw. Released points are
/// filled by the Laplace extension, which turns the jump into a smooth stretch. The grid's
/// points are `spacing` (x, y) pixels apart (see [`grid_points`]), so a step between two
/// points may be that many times larger. Returns how many points were released.
pub(super) fn release_folds(field: &DisplacementField, known: &mut [bool], spacing: (f32, f32)) -> usize {
    let max_step = (MAX_MOTION_STEP_PX * spacing.0, MAX_MOTION_STEP_PX * spacing.1);
    let (w, h) = (field.width as usize, field.height as usize);
    let mut jump = vec![false; w * h];
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !known[i] {
                continue;
            }
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            let neighbours = [(x + 1 < w).then_some((i + 1, max_step.0)), (y + 1 < h).then_some((i + w, max_step.1))];
            for (j, max_step) in neighbours.into_iter().flatten() {
                let step = (field.dx[i] - field.dx[j]).hypot(field.dy[i] - field.dy[j]);
                if known[j] && step > max_step {
                    jump[i] = true;
                    jump[j] = true;
                }
            }
        }
    }
    if x0 > x1 {
        return 0;
    }
    let size = (x1 - x0).max(y1 - y0) as f32;
    let radius = (FOLD_RADIUS_FRACTION * size).max(MIN_FOLD_RADIUS_PX);
    // Every known pixel within `radius` of a jump (exact Euclidean distance), measured in
    // the known pixels' box, where every jump lies.
    let limit = (radius * radius) as f64;
    let known_box = PixelWindow { x0, y0, w: x1 + 1 - x0, h: y1 + 1 - y0 };
    let distance = squared_distance_to(&known_box.crop_values(&jump, w), known_box.w, known_box.h);
    let mut released = 0;
    for (j, &d) in distance.iter().enumerate() {
        let i = known_box.photo_index(j, w);
        if known[i] && d <= limit {
            known[i] = false;
            released += 1;
        }
    }
    released
}

/// A face `scale` times the tuned size (see [`pixel_scale`](crate::fit::pixel_scale)) gets its warp field on a grid
/// of every `⌊scale / WARP_GRID_SCALE⌋`-th pixel: the field moves the photo by what the
/// face's shape does, smooth over many tuned pixels (and smoothed over 3 of them by
/// `field_smoothing_px`), so a grid cell of one tuned pixel loses little to bilinear
/// enlargement, while the render, the Laplace solve and the band of a 12-megapixel
/// portrait (041A21 enlarged 8×: scale 5.2, cells of 5 px) cost a 25th. Tested on a face 2.7 times the tuned size, sagging 70 px:
/// the photo moves as with the per-pixel field within 0.22 px for 99 % of the pixels,
/// and within a cell (2.2 px) where the rendered face ends and the Laplace fill begins.
const WARP_GRID_SCALE: f32 = 1.0;

/// Side (pixels) of the warp grid's cell for a face of `pixel_scale`; 1 below twice the
/// tuned size (all of FG-NET), where the field is computed at every pixel.
pub(super) fn warp_grid_step(pixel_scale: f32) -> usize {
    (pixel_scale / WARP_GRID_SCALE).floor().max(1.0) as usize
}

/// Points and their spacing (pixels) along a side of `n` pixels of the warp grid with
/// cells of about `grid` pixels: the first point on the first pixel, the last on the last,
/// so that the field meets the photo's border (the Laplace boundary) where it is.
pub(super) fn grid_points(n: u32, grid: usize) -> (u32, f32) {
    if grid <= 1 || n <= 1 {
        return (n, 1.0);
    }
    let points = (n - 1).div_ceil(grid as u32) + 1;
    (points, (n - 1) as f32 / (points - 1) as f32)
}

/// A warp field that covers a window of its grid only and is zero beyond it (its
/// outermost values are zero too, or lie on the photo's border).
#[derive(Clone)]
pub(super) struct WindowedField {
    pub(super) window: PixelWindow,
    /// The window's values.
    pub(super) field: DisplacementField,
}

#[cfg(test)]
impl WindowedField {
    /// The field at point `(x, y)` of the whole grid.
    fn get(&self, x: usize, y: usize) -> [f32; 2] {
        let PixelWindow { x0, y0, .. } = self.window;
        let inside = self.window.contains(x, y);
        inside.then(|| self.field.get((x - x0) as u32, (y - y0) as u32)).flatten().unwrap_or([0.0; 2])
    }
}

/// A field on the warp grid of a `w × h` photo with cells of about `grid` pixels (see
/// [`grid_points`]), read bilinearly at any point of the photo. At a pixel it gives the
/// same bits as the field pasted into the whole grid and enlarged (its border values are
/// zero, so every pixel beyond reads zeros, and one inside reads the same values at the
/// same fractions); the warp reads it at the fixed-point iteration's points directly, so
/// no field of every pixel is held (about 100 MB on a 24-megapixel portrait).
pub(super) struct PhotoField<'a> {
    field: &'a WindowedField,
    /// Pixels per grid step along x and y.
    spacing: (f32, f32),
    /// The photo's pixels the field can move (beyond them it is zero).
    pub(super) pixels: PixelWindow,
}

impl<'a> PhotoField<'a> {
    /// The field of the warp grid `field` of a `w × h` photo; an error names the photo's
    /// pixel of a grid point whose value is not finite.
    pub(super) fn new(field: &'a WindowedField, grid: usize, w: u32, h: u32) -> Result<Self, WarpError> {
        let ((_, sx), (_, sy)) = (grid_points(w, grid), grid_points(h, grid));
        let g = field.window;
        field.field.check_finite((g.x0, g.y0)).map_err(|e| match e {
            WarpError::NonFiniteValue { x, y, value } => WarpError::NonFiniteValue {
                x: (x as f32 * sx).round() as u32,
                y: (y as f32 * sy).round() as u32,
                value,
            },
            e => e,
        })?;
        let pixels = if grid <= 1 {
            g
        } else {
            let (last_x, last_y) = ((g.x0 + g.w).saturating_sub(1) as f32, (g.y0 + g.h).saturating_sub(1) as f32);
            let (gx0, gy0) = (g.x0 as f32, g.y0 as f32);
            PixelWindow::clipped(
                gx0 * sx - 1.0,
                gy0 * sy - 1.0,
                last_x * sx + 2.0,
                last_y * sy + 2.0,
                w as usize,
                h as usize,
            )
        };
        Ok(Self { field, spacing: (sx, sy), pixels })
    }

    /// The displacement at the photo's point `(x, y)` (pixel coordinates).
    pub(super) fn at(&self, x: f32, y: f32) -> [f32; 2] {
        if self.field.field.is_empty() {
            return [0.0; 2];
        }
        let (gx0, gy0) = (self.field.window.x0 as f32, self.field.window.y0 as f32);
        // With one pixel per step the division is exact: the warp of the whole field.
        sample_field(&self.field.field, x / self.spacing.0 - gx0, y / self.spacing.1 - gy0)
    }

    /// The photo warped by the field.
    pub(super) fn warp(&self, photo: &LinearImage) -> LinearImage {
        warp_by(photo, self.pixels, |x, y| self.at(x, y))
    }

    /// The photo and its alpha channel warped by the field (see [`warp_with_alpha_by`]).
    pub(super) fn warp_with_alpha(&self, photo: &LinearImage, alpha: &[f32]) -> (LinearImage, Vec<f32>) {
        warp_with_alpha_by(photo, alpha, self.pixels, |x, y| self.at(x, y))
    }
}

/// The rendered `field` on the warp grid (`known` where rendered) extended by the
/// Laplace solve and faded to zero by the warp band ([`AgeOptions::warp_band`]).
///
/// The solve runs on the face's box grown by [`AgeOptions::warp_solve_margin`], whose
/// border is held at zero as the photo's is. The band is zero beyond that box, so a
/// small face in a large photo solves a small problem, and the photo beyond the box does
/// not change the field.
pub(super) fn banded_extension(
    field: DisplacementField,
    known: Vec<bool>,
    options: &AgeOptions,
) -> Result<(WindowedField, SolveStats), AgeError> {
    let (w, h) = (field.width as usize, field.height as usize);
    let Some(face) = PixelWindow::around(known.iter().copied(), w, h, 0) else {
        return Err(WarpError::NoKnownPixels.into());
    };
    let size = (face.w - 1).max(face.h - 1) as f32;
    let (inner, outer) = options.warp_band;
    // Beyond `outer × size` of the face's box the band is zero (a chamfer distance is
    // at least the distance along each axis).
    let margin = options.warp_solve_margin.max(outer) * size;
    let window = if margin.is_finite() {
        let (x1, y1) = ((face.x0 + face.w) as f32, (face.y0 + face.h) as f32);
        PixelWindow::clipped(face.x0 as f32 - margin, face.y0 as f32 - margin, x1 + margin, y1 + margin, w, h)
    } else {
        PixelWindow::whole(w, h)
    };
    let part = DisplacementField {
        width: window.w as u32,
        height: window.h as u32,
        dx: window.crop_values(&field.dx, w),
        dy: window.crop_values(&field.dy, w),
    };
    let part_known = window.crop_values(&known, w);
    // Freed before the solve (a large photo's memory).
    drop((field, known));
    let (mut extended, stats) = extend_warp_field(&part, &part_known, &options.laplace)?;
    let band = band_weights(&part_known, part.width, part.height, inner * size, outer * size);
    for (i, &b) in band.iter().enumerate() {
        extended.dx[i] *= b;
        extended.dy[i] *= b;
    }
    Ok((WindowedField { window, field: extended }, stats))
}

/// Normalised Gaussian smoothing of the field over the known pixels only (unknown
/// pixels neither contribute nor change).
pub(super) fn smooth_known(field: &mut DisplacementField, known: &[bool], sigma: f32) {
    let weight: Vec<f32> = known.iter().map(|&k| if k { 1.0 } else { 0.0 }).collect();
    let blur = MaskedBlur::new(&weight, field.width as usize, field.height as usize, sigma);
    blur.apply(&mut field.dx);
    blur.apply(&mut field.dy);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_affine_field_is_enlarged_exactly() {
        // 33 × 25 pixels on cells of 4: 9 × 7 points, 4 pixels apart.
        let (gw, gh, grid) = (9u32, 7u32, 4usize);
        assert_eq!((grid_points(33, grid), grid_points(25, grid)), ((gw, 4.0), (gh, 4.0)));
        assert_eq!(grid_points(34, grid), (10, 33.0 / 9.0));
        let mut field = DisplacementField::zeros(gw, gh);
        for y in 0..gh as usize {
            for x in 0..gw as usize {
                field.dx[y * gw as usize + x] = 0.5 * x as f32 - 0.25 * y as f32;
                field.dy[y * gw as usize + x] = 2.0 + 0.1 * y as f32;
            }
        }
        let (w, h) = (33u32, 25u32);
        let field = WindowedField { window: PixelWindow::whole(gw as usize, gh as usize), field };
        let out = PhotoField::new(&field, grid, w, h).unwrap();
        assert_eq!(out.pixels, PixelWindow::whole(w as usize, h as usize));
        // At every pixel and between pixels.
        for y in 0..2 * h as usize - 1 {
            for x in 0..2 * w as usize - 1 {
                let (x, y) = (0.5 * x as f32, 0.5 * y as f32);
                let (gx, gy) = (x / 4.0, y / 4.0);
                let d = out.at(x, y);
                assert!(
                    (d[0] - (0.5 * gx - 0.25 * gy)).abs() < 1e-5 && (d[1] - (2.0 + 0.1 * gy)).abs() < 1e-5,
                    "({x}, {y})"
                );
            }
        }
        assert_eq!((warp_grid_step(0.5), warp_grid_step(1.9), warp_grid_step(2.0), warp_grid_step(8.3)), (1, 1, 2, 8));
    }

    /// A rendered sag (a disc of 20 px radius moving down 3 px, more at its bottom) at
    /// `centre` of a `w × h` photo.
    fn sagging_disc(w: u32, h: u32, centre: (f32, f32)) -> (DisplacementField, Vec<bool>) {
        let mut field = DisplacementField::zeros(w, h);
        let mut known = vec![false; (w * h) as usize];
        for (i, known) in known.iter_mut().enumerate() {
            let (x, y) = ((i % w as usize) as f32 - centre.0, (i / w as usize) as f32 - centre.1);
            if x.hypot(y) <= 20.0 {
                (field.dx[i], field.dy[i], *known) = (0.02 * x, 3.0 + 0.05 * y, true);
            }
        }
        (field, known)
    }

    #[test]
    fn the_warp_field_does_not_depend_on_the_photo_beyond_the_solve_window() {
        let options = AgeOptions::default();
        // The disc's box is 41 px, so the solve window reaches 40 px beyond it: within both
        // photos, the second showing 30 px more on the left and 20 px more above.
        let (small, (dx, dy)) = ((240u32, 200u32), (30usize, 20usize));
        let large = (400u32, 300u32);
        let (field_s, known_s) = sagging_disc(small.0, small.1, (100.0, 80.0));
        let (field_l, known_l) = sagging_disc(large.0, large.1, (100.0 + dx as f32, 80.0 + dy as f32));
        let (warp_s, _) = banded_extension(field_s.clone(), known_s.clone(), &options).unwrap();
        let (warp_l, _) = banded_extension(field_l.clone(), known_l.clone(), &options).unwrap();
        assert_eq!(
            warp_l.window,
            PixelWindow { x0: warp_s.window.x0 + dx, y0: warp_s.window.y0 + dy, ..warp_s.window }
        );
        let bits = |f: &WindowedField| (f.field.dx.iter().chain(&f.field.dy)).map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(bits(&warp_s) == bits(&warp_l), "the solve windows' fields differ");
        let moved = warp_s.field.dy.iter().filter(|&&v| v != 0.0).count();
        assert!(moved > 4000, "{moved} moved");
        // Solved on each whole photo, the band's field differs: the nearer border holds it
        // nearer zero.
        let whole = AgeOptions { warp_solve_margin: f32::INFINITY, ..AgeOptions::default() };
        let (whole_s, _) = banded_extension(field_s.clone(), known_s.clone(), &whole).unwrap();
        let (whole_l, _) = banded_extension(field_l, known_l, &whole).unwrap();
        let mut largest = 0.0f32;
        for y in 0..small.1 as usize {
            for x in 0..small.0 as usize {
                largest = largest.max((whole_s.get(x, y)[1] - whole_l.get(x + dx, y + dy)[1]).abs());
            }
        }
        assert!(largest > 0.05, "the whole photos' solves differ by {largest} px only");
        // The rendered pixels keep their motion, the band ends inside the window.
        let centre = 80 * small.0 as usize + 100;
        assert_eq!(warp_s.get(100, 80)[1], field_s.dy[centre]);
        assert_eq!(warp_s.get(100 + 20 + 20, 80), [0.0; 2], "beyond the band (0.45 × 40 px)");
    }

    /// `field` pasted into a zero field of the whole `w × h` grid.
    fn pasted(field: &WindowedField, w: u32, h: u32) -> WindowedField {
        let mut whole = DisplacementField::zeros(w, h);
        field.window.paste_values(&field.field.dx, &mut whole.dx, w as usize);
        field.window.paste_values(&field.field.dy, &mut whole.dy, w as usize);
        WindowedField { window: PixelWindow::whole(w as usize, h as usize), field: whole }
    }

    #[test]
    fn an_empty_field_moves_nothing() {
        let field =
            WindowedField { window: PixelWindow { x0: 4, y0: 2, w: 0, h: 0 }, field: DisplacementField::zeros(0, 0) };
        for grid in [1, 3] {
            let photo_field = PhotoField::new(&field, grid, 30, 20).unwrap();
            assert_eq!(photo_field.at(5.0, 3.0), [0.0; 2]);
            let photo = LinearImage::filled(30, 20, [0.25, 0.5, 0.75]);
            assert_eq!(photo_field.warp(&photo), photo);
        }
    }

    #[test]
    fn the_warp_of_the_solve_window_is_the_warp_of_the_whole_field() {
        let (gw, gh) = (240u32, 200u32);
        let (field, known) = sagging_disc(gw, gh, (100.0, 80.0));
        let (windowed, _) = banded_extension(field, known, &AgeOptions::default()).unwrap();
        assert!(windowed.window.len() < (gw * gh) as usize / 2, "{:?}", windowed.window);
        let whole = pasted(&windowed, gw, gh);
        // As the grid of a photo 3 times larger, and at every pixel.
        for (grid, (w, h)) in [(3usize, (3 * gw - 2, 3 * gh - 2)), (1, (gw, gh))] {
            let (part, all) =
                (PhotoField::new(&windowed, grid, w, h).unwrap(), PhotoField::new(&whole, grid, w, h).unwrap());
            let photo = LinearImage {
                width: w,
                height: h,
                pixels: (0..w * h)
                    .map(|i| [(i % w) as f32 / w as f32, (i / w) as f32 / h as f32, (i % 7) as f32 / 7.0])
                    .collect(),
            };
            let warped = part.warp(&photo);
            let bits = |image: &LinearImage| image.pixels.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert!(bits(&warped) == bits(&all.warp(&photo)), "grid {grid}: the windowed warp differs");
            let changed = warped.pixels.iter().zip(&photo.pixels).filter(|(a, b)| a != b).count();
            assert!(changed > 3000 * grid * grid, "grid {grid}: {changed} pixels moved");
            for (x, y) in [(0.0, 0.0), (w as f32 / 3.0 + 0.3, h as f32 / 2.0 - 0.6), ((w - 1) as f32, (h - 1) as f32)] {
                assert_eq!(part.at(x, y), all.at(x, y), "grid {grid}: ({x}, {y})");
            }
            // The field enlarged to every pixel and the whole photo warped by it: the same
            // bits on a grid of one pixel; on a coarser grid the fixed-point steps read the
            // grid's field between pixels where the enlarged field is bilinear between its
            // pixels' values, which differs by rounding only.
            let mut enlarged = DisplacementField::zeros(w, h);
            for (i, (dx, dy)) in enlarged.dx.iter_mut().zip(enlarged.dy.iter_mut()).enumerate() {
                [*dx, *dy] = all.at((i % w as usize) as f32, (i / w as usize) as f32);
            }
            let reference = crate::warp::warp_image(&photo, &enlarged).unwrap();
            let largest =
                warped.pixels.iter().flatten().zip(reference.pixels.iter().flatten()).map(|(a, b)| (a - b).abs());
            let largest = largest.fold(0.0f32, f32::max);
            if grid == 1 {
                assert!(bits(&warped) == bits(&reference), "grid 1: differs from the warp of the pasted field");
            } else {
                assert!(largest < 2e-3, "grid {grid}: {largest} from the warp of the enlarged field");
            }
        }
    }

    #[test]
    fn a_jump_in_the_rendered_motion_is_released_and_a_smooth_stretch_is_not() {
        // 100 × 100 known pixels; the lower half moves down 4 px (a chin in front of a neck
        // that stays), the upper half by a smooth 0…1 px ramp.
        let (w, h) = (100u32, 100u32);
        let mut field = DisplacementField::zeros(w, h);
        for y in 0..h as usize {
            for x in 0..w as usize {
                field.dy[y * w as usize + x] = if y >= 50 { 4.0 } else { y as f32 / 50.0 };
            }
        }
        let mut known = vec![true; (w * h) as usize];
        let released = release_folds(&field, &mut known, (1.0, 1.0));
        // Radius 3 % of 99 px → 3 px either side of the jump, all across.
        let at = |x: usize, y: usize| known[y * w as usize + x];
        assert!(released >= 6 * w as usize, "released {released}");
        for x in [0, 50, 99] {
            assert!(!at(x, 49) && !at(x, 50) && !at(x, 47) && !at(x, 52), "column {x}: the jump is kept");
            assert!(at(x, 40) && at(x, 60) && at(x, 10), "column {x}: smooth motion was released");
        }
        let mut smooth = DisplacementField::zeros(w, h);
        smooth.dy.iter_mut().enumerate().for_each(|(i, d)| *d = (i / w as usize) as f32 * 0.3);
        let mut all = vec![true; (w * h) as usize];
        assert_eq!(release_folds(&smooth, &mut all, (1.0, 1.0)), 0);
        // On a grid whose rows lie 4.2 px apart and columns 3 px, the 0.3 px steps per row
        // are 1.26 px per grid row: below 0.5 px per pixel of spacing, kept; with a row
        // spacing of 2 px (1 px allowed) they jump.
        let mut coarse = DisplacementField::zeros(w, h);
        coarse.dy.iter_mut().enumerate().for_each(|(i, d)| *d = (i / w as usize) as f32 * 1.26);
        let mut all = vec![true; (w * h) as usize];
        assert_eq!(release_folds(&coarse, &mut all, (3.0, 4.2)), 0);
        let mut all = vec![true; (w * h) as usize];
        assert!(release_folds(&coarse, &mut all, (4.2, 2.0)) > 0, "the row spacing sets the rows' threshold");
    }
}
