//! The procedural reference head of the phantom population: a deformed, closed
//! latitude–longitude sphere (cm, x = subject's left, y up, face along +z) whose front
//! is carved by analytic facial features (brow ridge, eye sockets and openings, nose,
//! cheekbones, naso-labial folds, lips, chin). The grid is denser on the face, and the
//! UV layout is the grid's own parameters, so the face also fills most of the texture
//! and the seam runs down the back of the head.

use faceage::render::vertex_normals;
use faceage_formats::model::{ReferenceMesh, Region};
use std::f32::consts::PI;

/// Grid columns around the head (the UV seam duplicates column 0 at u = 1).
const COLUMNS: usize = 176;
/// Grid rings from the top pole to the bottom pole (poles excluded).
const RINGS: usize = 144;

/// The reference head: topology, UVs, landmarks and regions, and its vertex positions.
#[derive(Clone, Debug)]
pub struct ReferenceHead {
    pub mesh: ReferenceMesh,
    pub positions: Vec<[f32; 3]>,
}

/// Builds the reference head (deterministic, no randomness).
pub fn reference_head() -> ReferenceHead {
    let positions = head_positions();
    let triangles = triangles();
    let (uvs, uv_triangles) = uv_layout();
    let normals = vertex_normals(&positions, &triangles);
    // The front: facing the viewer and ahead of the ears (excludes the chin's underside).
    let front: Vec<bool> = positions.iter().zip(&normals).map(|(p, n)| p[2] > 2.0 && n[2] > 0.05).collect();
    let landmarks = landmarks(&positions, &front);
    let regions = regions(&positions, &front);
    let mesh = ReferenceMesh { vertex_count: positions.len() as u32, triangles, uvs, uv_triangles, landmarks, regions };
    ReferenceHead { mesh, positions }
}

/// The texture coordinate of vertex `v` (for seam vertices, the u = 0 copy; for the
/// poles, the middle of the top / bottom row).
pub fn uv_of_vertex(head: &ReferenceHead, v: usize) -> [f32; 2] {
    let last = vertex_count() - 1;
    if v == 0 {
        return [0.5, 0.0];
    }
    if v >= last {
        return [0.5, 1.0];
    }
    let (i, j) = ((v - 1) % COLUMNS, (v - 1) / COLUMNS);
    head.mesh.uvs.get(j * (COLUMNS + 1) + i).copied().unwrap_or([grid_s(i), grid_t(j)])
}

fn vertex_count() -> usize {
    COLUMNS * RINGS + 2
}

#[inline]
fn grid_index(i: usize, j: usize) -> u32 {
    (1 + j * COLUMNS + i % COLUMNS) as u32
}

#[inline]
fn grid_s(i: usize) -> f32 {
    i as f32 / COLUMNS as f32
}

#[inline]
fn grid_t(j: usize) -> f32 {
    (j + 1) as f32 / (RINGS + 1) as f32
}

/// Longitude (0 = front, ±π = back) of texture column `s`: columns crowd on the face.
fn longitude(s: f32) -> f32 {
    let a = 2.0 * s - 1.0;
    const ALPHA: f32 = 0.55;
    PI * a * (ALPHA + (1.0 - ALPHA) * a.powi(6))
}

/// Polar angle (0 = top) of texture row `t`: rows crowd around the face's height.
fn polar(t: f32) -> f32 {
    const BETA: f32 = 0.45;
    PI * (t + BETA * (2.0 * PI * t).sin() / (2.0 * PI))
}

fn triangles() -> Vec<[u32; 3]> {
    let mut tris = Vec::with_capacity(2 * COLUMNS * RINGS);
    let top = 0u32;
    let bottom = (vertex_count() - 1) as u32;
    for i in 0..COLUMNS {
        tris.push([top, grid_index(i, 0), grid_index(i + 1, 0)]);
    }
    for j in 0..RINGS - 1 {
        for i in 0..COLUMNS {
            let tl = grid_index(i, j);
            let tr = grid_index(i + 1, j);
            let bl = grid_index(i, j + 1);
            let br = grid_index(i + 1, j + 1);
            split_quad(i, [tl, tr, bl, br], &mut tris);
        }
    }
    for i in 0..COLUMNS {
        tris.push([grid_index(i, RINGS - 1), bottom, grid_index(i + 1, RINGS - 1)]);
    }
    tris
}

/// UVs: `(COLUMNS + 1) × RINGS` grid points, then one top and one bottom pole copy per
/// column; the triangles list their corners in the same order as [`triangles`].
fn uv_layout() -> (Vec<[f32; 2]>, Vec<[u32; 3]>) {
    let mut uvs = Vec::with_capacity((COLUMNS + 1) * RINGS + 2 * COLUMNS);
    for j in 0..RINGS {
        for i in 0..=COLUMNS {
            uvs.push([grid_s(i), grid_t(j)]);
        }
    }
    let top0 = uvs.len() as u32;
    for i in 0..COLUMNS {
        uvs.push([(i as f32 + 0.5) / COLUMNS as f32, 0.0]);
    }
    let bottom0 = uvs.len() as u32;
    for i in 0..COLUMNS {
        uvs.push([(i as f32 + 0.5) / COLUMNS as f32, 1.0]);
    }
    let g = |i: usize, j: usize| (j * (COLUMNS + 1) + i) as u32;
    let mut tris = Vec::with_capacity(2 * COLUMNS * RINGS);
    for i in 0..COLUMNS {
        tris.push([top0 + i as u32, g(i, 0), g(i + 1, 0)]);
    }
    for j in 0..RINGS - 1 {
        for i in 0..COLUMNS {
            let (tl, tr, bl, br) = (g(i, j), g(i + 1, j), g(i, j + 1), g(i + 1, j + 1));
            split_quad(i, [tl, tr, bl, br], &mut tris);
        }
    }
    for i in 0..COLUMNS {
        tris.push([g(i, RINGS - 1), bottom0 + i as u32, g(i + 1, RINGS - 1)]);
    }
    (uvs, tris)
}

/// Two triangles of grid cell `column` with corners top-left, top-right, bottom-left,
/// bottom-right; the diagonals are mirrored across the face's midline so that shading
/// is symmetric. Positions and UVs share it, so their triangles stay in step.
fn split_quad(column: usize, [tl, tr, bl, br]: [u32; 4], tris: &mut Vec<[u32; 3]>) {
    if column < COLUMNS / 2 {
        tris.push([tl, bl, tr]);
        tris.push([tr, bl, br]);
    } else {
        tris.push([tl, bl, br]);
        tris.push([tl, br, tr]);
    }
}

#[inline]
fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// exp(−u²): the profile of every smooth bump of the phantom's shape.
#[inline]
pub(crate) fn g(u: f32) -> f32 {
    (-u * u).exp()
}

/// A 2D Gaussian bump centred at (cx, cy) with radii (sx, sy).
#[inline]
pub(crate) fn bump(x: f32, y: f32, cx: f32, cy: f32, sx: f32, sy: f32) -> f32 {
    g((x - cx) / sx) * g((y - cy) / sy)
}

/// Piecewise cubic (Catmull–Rom) interpolation of `(key, value)` pairs sorted by
/// decreasing key; clamped outside.
fn profile(points: &[(f32, f32)], y: f32) -> f32 {
    let n = points.len();
    if y >= points[0].0 {
        return points[0].1;
    }
    if y <= points[n - 1].0 {
        return points[n - 1].1;
    }
    let k = (0..n - 1).find(|&k| y <= points[k].0 && y >= points[k + 1].0).unwrap_or(0);
    let p = |m: isize| points[m.clamp(0, n as isize - 1) as usize].1;
    let (y0, y1) = (points[k].0, points[k + 1].0);
    let t = (y0 - y) / (y0 - y1);
    let k = k as isize;
    let (p0, p1, p2, p3) = (p(k - 1), p(k), p(k + 1), p(k + 2));
    0.5 * ((2.0 * p1)
        + (-p0 + p2) * t
        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t * t
        + (-p0 + 3.0 * p1 - 3.0 * p2 + p3) * t * t * t)
}

/// The undeformed head at longitude `lon`, polar angle `theta`.
fn base_point(lon: f32, theta: f32) -> [f32; 3] {
    let (st, ct) = theta.sin_cos();
    let (sl, cl) = lon.sin_cos();
    let y = if ct > 0.0 { 11.2 * ct } else { 11.0 * ct };
    // Narrower towards the jaw and chin.
    let half_width = 7.5 * (1.0 - 0.12 * smoothstep(-2.0, -10.0, y));
    let x = half_width * st * sl;
    let z = if cl > 0.0 {
        // A flatter front than an ellipse: raise cos to a power < 1 near the front.
        9.2 * st * cl.powf(1.0 - 0.45 * cl * cl)
    } else {
        10.0 * st * cl
    };
    // Bring the bottom forward so that the chin sits at the front and the underside
    // slopes back like a jaw.
    let z = z + 4.0 * (-ct).max(0.0).powi(2);
    [x, y, z]
}

/// Signed pseudo-distance (cm) to the almond-shaped opening of an eye at (x, y), with
/// `X = |x|`; negative inside.
pub(crate) fn eye_opening_distance(x: f32, y: f32) -> f32 {
    let u = x.abs() - EYE_X;
    let v = y - EYE_Y - 0.12 * u / EYE_HALF_WIDTH;
    let r = (u / EYE_HALF_WIDTH).abs();
    if r >= 1.0 {
        return (u.abs() - EYE_HALF_WIDTH) + 0.3 * v.abs();
    }
    let upper = 0.50 * (1.0 - r * r).powf(0.8);
    let lower = -0.38 * (1.0 - r * r).powf(0.9);
    (v - upper).max(lower - v).max(u.abs() - EYE_HALF_WIDTH)
}

const EYE_X: f32 = 3.15;
const EYE_Y: f32 = 0.05;
const EYE_HALF_WIDTH: f32 = 1.45;
const MOUTH_HALF_WIDTH: f32 = 2.45;

/// Height of the mouth line (where the lips meet) at `X = |x|`.
fn mouth_line(xa: f32) -> f32 {
    -7.0 + 0.10 * (xa / MOUTH_HALF_WIDTH).powi(2)
}

/// Upper border of the upper lip (with a cupid's bow).
fn upper_lip_border(xa: f32) -> f32 {
    let e = (1.0 - (xa / MOUTH_HALF_WIDTH).powi(2)).max(0.0);
    let bow = 0.10 * g((xa - 0.5) / 0.3) - 0.06 * g(xa / 0.2);
    mouth_line(xa) + (0.60 + bow) * e.sqrt()
}

/// Lower border of the lower lip.
fn lower_lip_border(xa: f32) -> f32 {
    let e = (1.0 - (xa / MOUTH_HALF_WIDTH).powi(2)).max(0.0);
    mouth_line(xa) - 0.85 * e.powf(0.6)
}

/// Nose height above the face at height `y` along the midline.
fn nose_height(y: f32) -> f32 {
    profile(
        &[
            (1.4, 0.0),
            (0.6, 0.35),
            (-0.5, 0.95),
            (-2.0, 1.7),
            (-3.2, 2.35),
            (-3.8, 2.55),
            (-4.3, 2.25),
            (-4.7, 1.2),
            (-5.0, 0.35),
            (-5.3, 0.0),
        ],
        y,
    )
}

/// Nose half-width at height `y`.
fn nose_half_width(y: f32) -> f32 {
    profile(&[(1.4, 1.0), (0.4, 0.8), (-1.5, 0.85), (-3.0, 1.05), (-3.9, 1.2), (-4.6, 1.1), (-5.3, 1.0)], y)
}

/// Forward displacement (cm, along +z) of the facial features at (x, y).
fn face_relief(x: f32, y: f32) -> f32 {
    let xa = x.abs();
    let mut dz = 0.0;

    // Forehead, brow ridge and glabella.
    let brow_y = 1.55 + 0.3 * g((xa - 3.0) / 1.6);
    dz += 0.5 * g((y - brow_y) / 0.75) * g((xa - 2.6) / 2.8);
    dz += 0.2 * bump(xa, y, 0.0, 1.3, 1.0, 0.8);
    dz -= 0.3 * bump(xa, y, 6.0, 2.5, 0.9, 1.8); // temples

    // Eye sockets, eyeballs and lids.
    dz -= 1.15 * bump(xa, y, EYE_X, 0.15, 1.9, 1.3);
    let rho2 = ((xa - EYE_X).powi(2) + (y - EYE_Y).powi(2)) / (1.7f32 * 1.7);
    dz += 0.6 * (1.0 - rho2).max(0.0).powf(1.2);
    let d = eye_opening_distance(x, y);
    let near_eye = bump(xa, y, EYE_X, EYE_Y, 2.2, 1.6);
    dz += 0.22 * smoothstep(-0.04, 0.12, d) * near_eye;
    // Upper-lid fold and its crease above the opening.
    let above = y - EYE_Y - 0.5;
    let lid_span = g((xa - EYE_X) / 1.4);
    dz += 0.10 * g((above - 0.15) / 0.15) * lid_span;
    dz -= 0.12 * g((above - 0.45) / 0.12) * lid_span;
    dz -= 0.15 * bump(xa, y, 2.7, -1.2, 0.9, 0.3); // tear trough

    // Nose: a ridge of varying height and width, a rounded tip, alae and nostrils.
    let w = nose_half_width(y);
    let across = (1.0 - (xa / w).powi(2)).max(0.0);
    dz += nose_height(y) * across * across;
    dz += 0.2 * bump(xa, y, 0.0, -3.75, 0.45, 0.45);
    dz += 0.8 * bump(xa, y, 1.3, -4.35, 0.45, 0.42);
    let ala_r = ((xa - 1.3).powi(2) + (y + 4.35).powi(2)).sqrt();
    dz -= 0.2 * g((ala_r - 0.6) / 0.12) * smoothstep(-4.9, -4.4, y);
    dz -= 0.5 * bump(xa, y, 0.55, -4.75, 0.3, 0.17);

    // Cheekbones and cheeks.
    dz += 0.45 * bump(xa, y, 4.4, -1.6, 1.4, 1.0);
    dz += 0.3 * bump(xa, y, 3.8, -4.5, 1.3, 1.4);

    // Naso-labial folds: a groove from the nose wing past the mouth corner, with the
    // cheek rolling over it laterally.
    let (p0, p1) = ([1.55f32, -4.3f32], [3.0f32, -7.9f32]);
    let seg = [p1[0] - p0[0], p1[1] - p0[1]];
    let len = (seg[0] * seg[0] + seg[1] * seg[1]).sqrt();
    let dir = [seg[0] / len, seg[1] / len];
    let rel = [xa - p0[0], y - p0[1]];
    let along = (rel[0] * dir[0] + rel[1] * dir[1]) / len;
    let perp = rel[0] * (-dir[1]) + rel[1] * dir[0]; // > 0 towards the cheek (lateral, up)
    let span = smoothstep(-0.1, 0.15, along) * (1.0 - smoothstep(0.8, 1.1, along));
    dz -= 0.28 * g(perp / 0.22) * span;
    dz += 0.2 * g((perp - 0.5) / 0.4) * span;

    // Muzzle (the curve of the teeth), philtrum, lips, mouth line.
    dz += 0.7 * bump(xa, y, 0.0, -6.3, 2.8, 2.0);
    dz -= 0.12 * bump(xa, y, 0.0, -5.6, 0.28, 0.45);
    dz += 0.06 * bump(xa, y, 0.45, -5.6, 0.15, 0.45);
    let e = (1.0 - (xa / MOUTH_HALF_WIDTH).powi(2)).max(0.0).sqrt();
    let ym = mouth_line(xa);
    if e > 0.0 {
        let yu = upper_lip_border(xa);
        let yl = lower_lip_border(xa);
        let tu = ((y - ym) / (yu - ym).max(1e-3)).clamp(0.0, 1.0);
        let tl = ((ym - y) / (ym - yl).max(1e-3)).clamp(0.0, 1.0);
        let lip = |t: f32| (PI * t.powf(0.75)).sin().max(0.0).powf(0.7);
        dz += 0.35 * e * if y >= ym { lip(tu) } else { 0.0 };
        dz += 0.42 * e * if y < ym { lip(tl) } else { 0.0 };
        // Vermilion border ridge of the upper lip.
        dz += 0.05 * e * g((y - yu) / 0.08);
    }
    dz -= 0.32 * g((y - ym) / 0.09) * smoothstep(MOUTH_HALF_WIDTH + 0.2, MOUTH_HALF_WIDTH - 0.3, xa);
    dz -= 0.2 * bump(xa, y, MOUTH_HALF_WIDTH, ym, 0.25, 0.25);

    // Mentolabial sulcus and chin.
    dz -= 0.3 * g((y + 8.6) / 0.45) * g(xa / 2.2);
    dz += 0.55 * bump(xa, y, 0.0, -9.9, 1.7, 1.0);
    dz
}

fn head_positions() -> Vec<[f32; 3]> {
    let mut base = Vec::with_capacity(vertex_count());
    base.push(base_point(0.0, 0.0));
    for j in 0..RINGS {
        let theta = polar(grid_t(j));
        for i in 0..COLUMNS {
            base.push(base_point(longitude(grid_s(i)), theta));
        }
    }
    base.push(base_point(0.0, PI));
    // The relief applies along +z, on the front-facing part of the base head only, so
    // that the back and the underside of the chin keep their shape.
    let normals = vertex_normals(&base, &triangles());
    base.iter()
        .zip(&normals)
        .map(|(p, n)| {
            let w = smoothstep(0.15, 0.55, n[2]);
            if w > 0.0 {
                [p[0], p[1], p[2] + w * face_relief(p[0], p[1])]
            } else {
                *p
            }
        })
        .collect()
}

/// The 68 iBUG landmarks' (x, y) targets on the face, in iBUG order.
fn landmark_targets() -> Vec<[f32; 2]> {
    let mut t = Vec::with_capacity(68);
    // 0–16 jaw, from the subject's right ear (x < 0) round the chin to the left ear.
    for k in 0..17 {
        let a = PI * k as f32 / 16.0;
        t.push([-6.8 * a.cos(), -1.0 - 9.9 * a.sin()]);
    }
    // 17–21 right brow (outer to inner), 22–26 left brow (inner to outer).
    let brow = |xa: f32| 1.75 + 0.45 * g((xa - 3.0) / 1.6);
    for k in 0..5 {
        let xa = 5.2 - k as f32 * 0.95;
        t.push([-xa, brow(xa)]);
    }
    for k in 0..5 {
        let xa = 1.4 + k as f32 * 0.95;
        t.push([xa, brow(xa)]);
    }
    // 27–30 nose bridge down to the tip.
    for y in [0.3, -0.9, -2.2, -3.8] {
        t.push([0.0, y]);
    }
    // 31–35 the bottom of the nose, right ala to left ala.
    for (x, y) in [(-1.0, -4.55), (-0.5, -4.8), (0.0, -4.95), (0.5, -4.8), (1.0, -4.55)] {
        t.push([x, y]);
    }
    // 36–41 right eye: outer corner, upper lid ×2, inner corner, lower lid ×2.
    let eye = |side: f32, u: f32, upper: bool| {
        let r = (u / EYE_HALF_WIDTH).abs().min(1.0);
        let v = if upper { 0.50 * (1.0 - r * r).powf(0.8) } else { -0.38 * (1.0 - r * r).powf(0.9) };
        [side * (EYE_X + u), EYE_Y + 0.12 * u / EYE_HALF_WIDTH + v]
    };
    let h = EYE_HALF_WIDTH;
    for (u, up) in [(h, true), (0.35 * h, true), (-0.35 * h, true), (-h, true), (-0.35 * h, false), (0.35 * h, false)] {
        t.push(eye(-1.0, u, up));
    }
    // 42–47 left eye: inner corner, upper lid ×2, outer corner, lower lid ×2.
    for (u, up) in [(-h, true), (-0.35 * h, true), (0.35 * h, true), (h, true), (0.35 * h, false), (-0.35 * h, false)] {
        t.push(eye(1.0, u, up));
    }
    // 48–59 outer lip: right corner, upper border to the left corner, lower border back.
    let m = MOUTH_HALF_WIDTH;
    for xs in [-1.0f32, -0.6, -0.25, 0.0, 0.25, 0.6, 1.0] {
        let xa = (xs * m).abs();
        let y = if xs.abs() >= 1.0 { mouth_line(xa) } else { upper_lip_border(xa) };
        t.push([xs * m * 0.97, y]);
    }
    for xs in [0.6f32, 0.25, 0.0, -0.25, -0.6] {
        let xa = (xs * m).abs();
        t.push([xs * m, lower_lip_border(xa)]);
    }
    // 60–67 inner lip: right corner, upper inner edge, left corner, lower inner edge.
    t.push([-0.85 * m, mouth_line(0.85 * m)]);
    for xs in [-0.35f32, 0.0, 0.35] {
        t.push([xs * m, mouth_line((xs * m).abs()) + 0.1]);
    }
    t.push([0.85 * m, mouth_line(0.85 * m)]);
    for xs in [0.35f32, 0.0, -0.35] {
        t.push([xs * m, mouth_line((xs * m).abs()) - 0.1]);
    }
    t
}

/// Each landmark is the front vertex nearest (in x, y) to its target, never one
/// already taken by an earlier landmark.
fn landmarks(positions: &[[f32; 3]], front: &[bool]) -> Vec<u32> {
    let front: Vec<usize> = (0..positions.len()).filter(|&v| front[v]).collect();
    let mut taken: Vec<u32> = Vec::with_capacity(68);
    for target in landmark_targets() {
        let best = front
            .iter()
            .copied()
            .filter(|&v| !taken.contains(&(v as u32)))
            .min_by(|&a, &b| {
                let d = |v: usize| {
                    let p = positions[v];
                    (p[0] - target[0]).powi(2) + (p[1] - target[1]).powi(2)
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(0);
        taken.push(best as u32);
    }
    taken
}

/// Named vertex sets of the face, from analytic masks on (x, y) of the front.
fn regions(positions: &[[f32; 3]], front: &[bool]) -> Vec<Region> {
    type Mask = fn(f32, f32) -> bool;
    let masks: [(&str, Mask); 10] = [
        ("face", |x, y| (x / 6.6).powi(2) + ((y + 1.5) / 9.6).powi(2) <= 1.0 && y < 7.5),
        ("eyes", |x, y| eye_opening_distance(x, y) < 0.0),
        ("brows", |x, y| {
            let xa = x.abs();
            let c = 1.75 + 0.45 * g((xa - 3.0) / 1.6);
            (1.0..=5.6).contains(&xa) && (y - c).abs() < 0.45
        }),
        ("lips", |x, y| {
            let xa = x.abs();
            xa < MOUTH_HALF_WIDTH && y <= upper_lip_border(xa) + 0.05 && y >= lower_lip_border(xa) - 0.05
        }),
        ("nose", |x, y| (-5.2..=1.0).contains(&y) && x.abs() <= nose_half_width(y) + if y < -3.7 { 0.9 } else { 0.2 }),
        ("crows_feet", |x, y| {
            let u = x.abs() - (EYE_X + EYE_HALF_WIDTH);
            (0.2..=1.8).contains(&u) && (y - 0.2).abs() <= 1.0
        }),
        ("forehead", |x, y| (2.6..=7.5).contains(&y) && x.abs() <= 5.0 - 0.1 * (y - 2.6)),
        ("nasolabial", |x, y| {
            let xa = x.abs();
            let (p0, p1) = ([1.55f32, -4.3f32], [3.0f32, -7.9f32]);
            let seg = [p1[0] - p0[0], p1[1] - p0[1]];
            let len2 = seg[0] * seg[0] + seg[1] * seg[1];
            let s = (((xa - p0[0]) * seg[0] + (y - p0[1]) * seg[1]) / len2).clamp(0.0, 1.0);
            let q = [p0[0] + s * seg[0], p0[1] + s * seg[1]];
            (xa - q[0]).powi(2) + (y - q[1]).powi(2) <= 0.45 * 0.45
        }),
        ("cheeks", |x, y| ((x.abs() - 4.0) / 1.7).powi(2) + ((y + 3.3) / 1.9).powi(2) <= 1.0),
        ("jowls", |x, y| ((x.abs() - 4.3) / 1.5).powi(2) + ((y + 8.0) / 1.5).powi(2) <= 1.0),
    ];
    let eyes: Vec<bool> =
        positions.iter().zip(front).map(|(&p, &f)| f && eye_opening_distance(p[0], p[1]) < 0.0).collect();
    let mut out = vec![Region {
        name: "skin".into(),
        vertices: (0..positions.len() as u32).filter(|&v| !eyes[v as usize]).collect(),
    }];
    for (name, mask) in masks {
        let vertices = (0..positions.len() as u32)
            .filter(|&v| {
                let p = positions[v as usize];
                front[v as usize] && mask(p[0], p[1])
            })
            .collect();
        out.push(Region { name: name.into(), vertices });
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use faceage::render::{rasterize, Camera, ShLight, NO_TRIANGLE};

    fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }
    fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    }
    fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    #[test]
    fn head_is_large_and_sized_like_a_head() {
        let h = reference_head();
        assert!(h.positions.len() >= 20_000, "{} vertices", h.positions.len());
        assert_eq!(h.mesh.vertex_count as usize, h.positions.len());
        let ext = |k: usize| {
            let lo = h.positions.iter().map(|p| p[k]).fold(f32::INFINITY, f32::min);
            let hi = h.positions.iter().map(|p| p[k]).fold(f32::NEG_INFINITY, f32::max);
            hi - lo
        };
        assert!((13.0..17.0).contains(&ext(0)), "width {}", ext(0));
        assert!((20.0..24.0).contains(&ext(1)), "height {}", ext(1));
        assert!((17.0..23.0).contains(&ext(2)), "depth {}", ext(2));
    }

    #[test]
    fn landmarks_are_distinct_and_in_ibug_order() {
        let h = reference_head();
        let l = &h.mesh.landmarks;
        assert_eq!(l.len(), 68);
        let mut s = l.clone();
        s.sort();
        s.dedup();
        assert_eq!(s.len(), 68, "landmarks share vertices");
        assert!(l.iter().all(|&v| (v as usize) < h.positions.len()));
        let p: Vec<[f32; 3]> = l.iter().map(|&v| h.positions[v as usize]).collect();
        assert!(p[0][0] < -5.0 && p[16][0] > 5.0, "jaw ends {:?} {:?}", p[0], p[16]);
        let max_z = (0..68).max_by(|&a, &b| p[a][2].total_cmp(&p[b][2])).unwrap();
        assert_eq!(max_z, 30, "nose tip is not the most forward landmark");
        let min_y = (0..68).min_by(|&a, &b| p[a][1].total_cmp(&p[b][1])).unwrap();
        assert_eq!(min_y, 8, "chin is not the lowest landmark");
        let mean_y = |r: std::ops::Range<usize>| r.clone().map(|k| p[k][1]).sum::<f32>() / r.len() as f32;
        assert!(mean_y(36..48) > mean_y(27..36), "eyes not above nose");
        assert!(mean_y(27..36) > mean_y(48..68), "nose not above mouth");
        assert!(mean_y(17..27) > mean_y(36..48), "brows not above eyes");
        // Right side (image left) has x < 0 for every paired feature.
        for (r, lft) in [(17, 26), (36, 45), (39, 42), (48, 54), (31, 35)] {
            assert!(p[r][0] < 0.0 && p[lft][0] > 0.0, "landmarks {r}/{lft} on the wrong sides");
        }
    }

    #[test]
    fn triangles_are_proper_and_face_outwards() {
        let h = reference_head();
        let mut volume = 0.0f64;
        for t in &h.mesh.triangles {
            let [a, b, c] = t.map(|i| h.positions[i as usize]);
            let n = cross(sub(b, a), sub(c, a));
            assert!(dot(n, n).sqrt() > 1e-6, "degenerate triangle {t:?}");
            volume += dot(a, cross(b, c)) as f64 / 6.0;
        }
        assert!(volume > 0.0, "signed volume {volume}");
        // Every edge is shared by exactly two triangles in opposite directions (closed).
        let mut edges: Vec<(u32, u32)> =
            h.mesh.triangles.iter().flat_map(|t| (0..3).map(move |k| (t[k], t[(k + 1) % 3]))).collect();
        edges.sort_unstable();
        let n = edges.len();
        edges.dedup();
        assert_eq!(edges.len(), n, "an edge is used twice in the same direction");
        assert!(edges.iter().all(|&(a, b)| edges.binary_search(&(b, a)).is_ok()), "open edge");
        let normals = vertex_normals(&h.positions, &h.mesh.triangles);
        let face = &h.mesh.regions.iter().find(|r| r.name == "face").unwrap().vertices;
        let mean_nz = face.iter().map(|&v| normals[v as usize][2]).sum::<f32>() / face.len() as f32;
        assert!(mean_nz > 0.5, "face normals point along z by {mean_nz}");
    }

    #[test]
    fn regions_are_named_and_non_empty() {
        let h = reference_head();
        let names = [
            "skin",
            "face",
            "eyes",
            "brows",
            "lips",
            "nose",
            "crows_feet",
            "forehead",
            "nasolabial",
            "cheeks",
            "jowls",
        ];
        for name in names {
            let r = h.mesh.regions.iter().find(|r| r.name == name);
            assert!(r.is_some_and(|r| !r.vertices.is_empty()), "region {name} missing or empty");
        }
        assert_eq!(h.mesh.regions.len(), names.len());
    }

    #[test]
    fn uv_layout_matches_triangles_and_keeps_the_face_whole() {
        let h = reference_head();
        assert_eq!(h.mesh.uv_triangles.len(), h.mesh.triangles.len());
        assert!(h.mesh.uvs.iter().all(|uv| (0.0..=1.0).contains(&uv[0]) && (0.0..=1.0).contains(&uv[1])));
        // Texture and 3D agree on every corner except at the seam and the poles.
        for (t, ut) in h.mesh.triangles.iter().zip(&h.mesh.uv_triangles) {
            for k in 0..3 {
                let a = uv_of_vertex(&h, t[k] as usize);
                let b = h.mesh.uvs[ut[k] as usize];
                let seam = (a[0] - b[0]).abs() == 1.0 || a[1] == 0.0 || a[1] == 1.0;
                assert!(seam || (a[0] - b[0]).abs() + (a[1] - b[1]).abs() < 1e-6);
            }
        }
        // The face keeps away from the seam (u = 0) and spans a good part of the texture.
        let face = &h.mesh.regions.iter().find(|r| r.name == "face").unwrap().vertices;
        let us: Vec<f32> = face.iter().map(|&v| uv_of_vertex(&h, v as usize)[0]).collect();
        let (lo, hi) = us.iter().fold((1.0f32, 0.0f32), |(l, h), &u| (l.min(u), h.max(u)));
        assert!(lo > 0.1 && hi < 0.9 && hi - lo > 0.5, "face u range {lo}..{hi}");
    }

    #[test]
    fn head_is_deterministic() {
        let a = reference_head();
        let b = reference_head();
        assert_eq!(a.mesh, b.mesh);
        assert!(a.positions.iter().zip(&b.positions).all(|(p, q)| p.map(f32::to_bits) == q.map(f32::to_bits)));
    }

    /// Renders `positions` frontally, rotated by `yaw` about the y axis, to a PNG.
    pub(crate) fn render_png(mesh: &ReferenceMesh, positions: &[[f32; 3]], yaw: f32, path: &str) {
        let (s, c) = yaw.sin_cos();
        let rotated: Vec<[f32; 3]> =
            positions.iter().map(|p| [c * p[0] + s * p[2], p[1], -s * p[0] + c * p[2]]).collect();
        let (w, hgt) = (512u32, 640u32);
        let cam = Camera::frontal(60.0, 1500.0, w, hgt);
        let screen = cam.project_all(&rotated);
        let raster = rasterize(&screen, &mesh.triangles, w, hgt, false);
        let normals = vertex_normals(&rotated, &mesh.triangles);
        let light = ShLight::directional([0.3, 0.4, 1.0], [0.85; 3]).add(&ShLight::ambient([0.2; 3]));
        let mut img = image::RgbImage::new(w, hgt);
        for (i, px) in img.pixels_mut().enumerate() {
            *px = if raster.triangle[i] == NO_TRIANGLE {
                image::Rgb([40, 40, 60])
            } else {
                let n = raster.interpolate(i, &mesh.triangles, &normals).unwrap();
                let len = dot(n, n).sqrt().max(1e-6);
                let sh = light.shade(n.map(|v| v / len));
                image::Rgb(sh.map(|v| (v.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0) as u8))
            };
        }
        img.save(path).unwrap();
    }

    #[test]
    #[ignore = "writes /tmp/head.png for a visual check"]
    fn render_reference_head() {
        let h = reference_head();
        render_png(&h.mesh, &h.positions, 0.0, "/tmp/head.png");
        render_png(&h.mesh, &h.positions, 0.6, "/tmp/head_34.png");
        render_png(&h.mesh, &h.positions, PI / 2.0, "/tmp/head_side.png");
    }
}
