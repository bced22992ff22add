//! Wrinkles of the phantom subjects: thin dark lines whose depth grows linearly after a
//! per-region onset age (crow's feet first, then forehead, naso-labial folds, cheeks
//! last). Every length is in cm on the head surface, so the lines look the same at every
//! texture resolution; where each subject's lines lie depends on its seed.

use super::fields::{hash_unit, mix64};
use super::texels::{Anatomy, TexelMap};
use faceage_formats::truth::WrinkleTruth;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// A texel counts as wrinkled in the returned mask when its albedo is darkened by at
/// least this fraction.
pub const VISIBLE_DARKENING: f32 = 0.04;

/// Deepest darkening (fraction of albedo) any line reaches.
pub const MAX_DEPTH: f32 = 0.7;

/// Years after onset over which lines grow to their full length and width.
const MATURING_YEARS: f32 = 25.0;

/// The regions in the order their wrinkles appear. `depth_per_year` is the fraction of
/// the albedo a line's centre loses per year after onset (the albedo is multiplied by
/// `1 − depth · profile`).
pub fn wrinkle_schedule() -> Vec<WrinkleTruth> {
    [("crows_feet", 30.0, 0.010), ("forehead", 38.0, 0.009), ("nasolabial", 45.0, 0.010), ("cheeks", 55.0, 0.008)]
        .into_iter()
        .map(|(region, onset_age, depth_per_year)| WrinkleTruth {
            region: region.to_string(),
            onset_age,
            depth_per_year,
        })
        .collect()
}

/// Depth of a region's lines at `age` (0 before onset).
pub fn depth_at(w: &WrinkleTruth, age: f32) -> f32 {
    (w.depth_per_year * (age - w.onset_age)).clamp(0.0, MAX_DEPTH)
}

/// Region kinds the painter knows how to draw.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    CrowsFeet,
    Forehead,
    Nasolabial,
    Cheeks,
}

impl Kind {
    fn of(region: &str) -> Option<Kind> {
        match region {
            "crows_feet" => Some(Kind::CrowsFeet),
            "forehead" => Some(Kind::Forehead),
            "nasolabial" => Some(Kind::Nasolabial),
            "cheeks" => Some(Kind::Cheeks),
            _ => None,
        }
    }

    fn weights<'a>(&self, a: &'a Anatomy) -> &'a [f32] {
        match self {
            Kind::CrowsFeet => &a.crows_feet,
            Kind::Forehead => &a.forehead,
            Kind::Nasolabial => &a.nasolabial,
            Kind::Cheeks => &a.cheeks,
        }
    }
}

/// A crow's-foot line radiating from an eye's outer corner.
struct Ray {
    side: usize,
    angle: f32,
    bend: f32,
    start: f32,
    length: f32,
    strength: f32,
}

/// A horizontal forehead line.
struct Furrow {
    y: f32,
    arch: f32,
    wave: f32,
    wave_k: f32,
    phase: f32,
    centre_x: f32,
    half_length: f32,
    strength: f32,
}

/// The layout of one subject's lines, all in cm.
struct Layout {
    corners: [[f32; 3]; 2],
    rays: Vec<Ray>,
    furrows: Vec<Furrow>,
    /// Per side, a polyline along the naso-labial fold and a strength.
    folds: Vec<(Vec<[f32; 2]>, f32)>,
    cheek_angle: [f32; 2],
    cheek_spacing: f32,
    cheek_key: u64,
}

fn gauss(d: f32, sigma: f32) -> f32 {
    (-(d * d) / (2.0 * sigma * sigma)).exp()
}

/// 0 at `a`, 1 at `b` (either order), smooth in between.
fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Weight of position `t` along a line of `[0, length]` with soft ends.
fn taper(t: f32, length: f32) -> f32 {
    let fade = (0.3 * length).clamp(1e-3, 0.5);
    smoothstep(0.0, fade, t) * smoothstep(length, length - fade, t)
}

impl Layout {
    fn new(map: &TexelMap, anatomy: &Anatomy, seed: u64) -> Self {
        let mut rng = Pcg64::seed_from_u64(mix64(seed ^ 0x5752_494E_4B4C_4553));
        let lm = &anatomy.landmarks;
        let corners = [lm[36], lm[45]];

        let mut rays = Vec::new();
        for side in 0..2 {
            let n = rng.random_range(4..=6);
            for k in 0..n {
                let f = (k as f32 + 0.2 + 0.6 * rng.random::<f32>()) / n as f32;
                rays.push(Ray {
                    side,
                    angle: -0.9 + 1.6 * f,
                    bend: 0.15 * (rng.random::<f32>() * 2.0 - 1.0),
                    start: 0.3 + 0.25 * rng.random::<f32>(),
                    length: 1.0 + 0.9 * rng.random::<f32>(),
                    strength: 0.6 + 0.4 * rng.random::<f32>(),
                });
            }
        }

        let brow_top = lm[17..27].iter().map(|p| p[1]).fold(f32::MIN, f32::max);
        let n = rng.random_range(3..=5);
        let spacing = 0.9 + 0.4 * rng.random::<f32>();
        let furrows = (0..n)
            .map(|j| Furrow {
                y: brow_top + 0.9 + j as f32 * spacing + 0.2 * (rng.random::<f32>() - 0.5),
                arch: 0.03 * (rng.random::<f32>() - 0.3),
                wave: 0.15 * rng.random::<f32>(),
                wave_k: 0.5 + 0.7 * rng.random::<f32>(),
                phase: std::f32::consts::TAU * rng.random::<f32>(),
                centre_x: 0.8 * (rng.random::<f32>() * 2.0 - 1.0),
                half_length: 2.5 + 2.0 * rng.random::<f32>(),
                strength: 0.6 + 0.4 * rng.random::<f32>(),
            })
            .collect();

        // Naso-labial folds: along each side's naso-labial region (its principal axis
        // in the frontal plane), bowing slightly outwards (a quadratic Bézier).
        let mut folds = Vec::new();
        for (side, axis) in nasolabial_axes(map, anatomy).into_iter().enumerate() {
            let Some((a, b)) = axis else { continue };
            let s = if side == 0 { -1.0 } else { 1.0 };
            let mut jit = || 0.15 * (rng.random::<f32>() * 2.0 - 1.0);
            let (a, b) = ([a[0] + s * jit(), a[1] + jit()], [b[0] + s * jit(), b[1] + jit()]);
            let bow = 0.05 + 0.15 * rng.random::<f32>();
            let c = [(a[0] + b[0]) * 0.5 + s * bow, (a[1] + b[1]) * 0.5];
            let points = (0..=16)
                .map(|k| {
                    let t = k as f32 / 16.0;
                    let (u, v, w) = ((1.0 - t) * (1.0 - t), 2.0 * t * (1.0 - t), t * t);
                    [u * a[0] + v * c[0] + w * b[0], u * a[1] + v * c[1] + w * b[1]]
                })
                .collect();
            folds.push((points, 0.8 + 0.2 * rng.random::<f32>()));
        }

        let cheek_angle = [0, 1].map(|_| (70.0 + 15.0 * rng.random::<f32>()).to_radians());
        Self {
            corners,
            rays,
            furrows,
            folds,
            cheek_angle,
            cheek_spacing: 0.45 + 0.2 * rng.random::<f32>(),
            cheek_key: rng.random(),
        }
    }

    /// Line profile in [0, 1] of `kind` at head point `p`; `m` in [0, 1] is how far the
    /// lines have matured (length and width grow with it).
    fn profile(&self, kind: Kind, p: [f32; 3], m: f32) -> f32 {
        let grow = 0.45 + 0.55 * m;
        match kind {
            Kind::CrowsFeet => {
                let sigma = 0.03 * (0.8 + 0.5 * m);
                let mut best = 0.0f32;
                for (side, c) in self.corners.iter().enumerate() {
                    let s = if side == 0 { -1.0 } else { 1.0 };
                    let dx = (p[0] - c[0]) * s;
                    if dx < -0.2 {
                        continue;
                    }
                    // Outward along the surface ≈ horizontal distance in x–z.
                    let h = (dx * dx + (p[2] - c[2]).powi(2)).sqrt();
                    let dy = p[1] - c[1];
                    let r = (h * h + dy * dy).sqrt();
                    let theta = dy.atan2(h);
                    for ray in self.rays.iter().filter(|r| r.side == side) {
                        let t = r - ray.start;
                        let len = ray.length * grow;
                        if t <= 0.0 || t >= len {
                            continue;
                        }
                        let dtheta = theta - (ray.angle + ray.bend * t);
                        let d = r * dtheta.sin().abs();
                        best = best.max(ray.strength * gauss(d, sigma) * taper(t, len));
                    }
                }
                best
            }
            Kind::Forehead => {
                let sigma = 0.045 * (0.8 + 0.5 * m);
                let mut best = 0.0f32;
                for f in &self.furrows {
                    let x = p[0] - f.centre_x;
                    let y = f.y + f.arch * x * x + f.wave * (f.wave_k * x + f.phase).sin();
                    let d = (p[1] - y).abs();
                    if d > 4.0 * sigma {
                        continue;
                    }
                    let half = f.half_length * grow;
                    let along = taper(x + half, 2.0 * half);
                    // Lines break up into segments where this slow wave dips.
                    let breaks = smoothstep(-0.6, 0.0, (1.7 * x + f.phase * 3.0).sin());
                    best = best.max(f.strength * gauss(d, sigma) * along * breaks);
                }
                best
            }
            Kind::Nasolabial => {
                let sigma = 0.09 * (0.8 + 0.5 * m);
                let mut best = 0.0f32;
                for (points, strength) in &self.folds {
                    let (d, t) = polyline_distance(points, [p[0], p[1]]);
                    // The fold deepens from beside the nose downwards.
                    let along = taper(t, grow);
                    best = best.max(strength * gauss(d, sigma) * along);
                }
                best
            }
            Kind::Cheeks => {
                let sigma = 0.025 * (0.8 + 0.5 * m);
                let side = usize::from(p[0] > 0.0);
                let s = if side == 0 { -1.0 } else { 1.0 };
                let a = self.cheek_angle[side];
                // Across/along coordinates in the frontal plane, slanting outwards-down.
                let (ca, sa) = (a.cos(), a.sin());
                let (x, y) = (p[0] * s, p[1]);
                let across = x * sa - y * ca;
                let along = x * ca + y * sa;
                let q = across / self.cheek_spacing;
                let k = q.round();
                let jitter = 0.25 * (hash_unit(self.cheek_key, k as i64, side as i64, 0) - 0.5);
                let d = (q - k - jitter).abs() * self.cheek_spacing;
                // Each line is a segment of random offset and length.
                let h = |c: i64| hash_unit(self.cheek_key, k as i64, side as i64, c);
                let len = (0.8 + 1.2 * h(1)) * grow;
                let t = along - (-8.0 + 16.0 * h(2));
                let t = t.rem_euclid(4.0);
                let strength = if h(3) < 0.75 { 0.6 + 0.4 * h(4) } else { 0.0 };
                strength * gauss(d, sigma) * taper(t, len)
            }
        }
    }
}

/// Per side (subject's right, left), the ends of the principal axis in the frontal
/// (x, y) plane of the core of the naso-labial region, if the head has one.
fn nasolabial_axes(map: &TexelMap, anatomy: &Anatomy) -> [Option<([f32; 2], [f32; 2])>; 2] {
    let core = |i: usize| anatomy.nasolabial[i] > 0.5;
    [0usize, 1].map(|side| {
        let on_side = |p: [f32; 3]| (p[0] > 0.0) == (side == 1);
        let pts: Vec<[f64; 2]> = map
            .covered
            .iter()
            .map(|&i| i as usize)
            .filter(|&i| core(i) && on_side(map.position[i]))
            .map(|i| [map.position[i][0] as f64, map.position[i][1] as f64])
            .collect();
        if pts.len() < 3 {
            return None;
        }
        let n = pts.len() as f64;
        let m = [pts.iter().map(|p| p[0]).sum::<f64>() / n, pts.iter().map(|p| p[1]).sum::<f64>() / n];
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for p in &pts {
            let (dx, dy) = (p[0] - m[0], p[1] - m[1]);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        // Major eigenvector of the 2×2 covariance.
        let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let d = [angle.cos(), angle.sin()];
        let proj = |p: &[f64; 2]| (p[0] - m[0]) * d[0] + (p[1] - m[1]) * d[1];
        let lo = pts.iter().map(proj).fold(f64::MAX, f64::min);
        let hi = pts.iter().map(proj).fold(f64::MIN, f64::max);
        let at = |t: f64| [(m[0] + t * d[0]) as f32, (m[1] + t * d[1]) as f32];
        // Start at the upper end (beside the nose).
        let (a, b) = (at(lo), at(hi));
        Some(if a[1] >= b[1] { (a, b) } else { (b, a) })
    })
}

/// Distance from `p` to a polyline and the position of the nearest point along it
/// (0 at the first point, 1 at the last).
fn polyline_distance(points: &[[f32; 2]], p: [f32; 2]) -> (f32, f32) {
    let segments = (points.len() - 1) as f32;
    let mut best = (f32::MAX, 0.0);
    for (k, w) in points.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let ab = [b[0] - a[0], b[1] - a[1]];
        let ap = [p[0] - a[0], p[1] - a[1]];
        let l2 = ab[0] * ab[0] + ab[1] * ab[1];
        let u = if l2 > 0.0 { ((ap[0] * ab[0] + ap[1] * ab[1]) / l2).clamp(0.0, 1.0) } else { 0.0 };
        let d = ((ap[0] - u * ab[0]).powi(2) + (ap[1] - u * ab[1]).powi(2)).sqrt();
        if d < best.0 {
            best = (d, (k as f32 + u) / segments);
        }
    }
    best
}

/// Darkens `albedo` along one subject's wrinkle lines at `age` and returns the 0/1
/// mask of texels darkened by at least [`VISIBLE_DARKENING`]. A region's lines have
/// depth `depth_per_year · (age − onset)` (clamped to [0, [`MAX_DEPTH`]]), fade in with
/// the region's soft weight, and grow in length and width over `MATURING_YEARS`;
/// unknown region names are ignored.
pub fn paint_wrinkles(
    map: &TexelMap,
    anatomy: &Anatomy,
    schedule: &[WrinkleTruth],
    age: f32,
    seed: u64,
    albedo: &mut [[f32; 3]],
) -> Vec<u8> {
    let mut mask = vec![0u8; map.len()];
    let active: Vec<(Kind, f32, f32)> = schedule
        .iter()
        .filter_map(|w| {
            let depth = depth_at(w, age);
            let kind = Kind::of(&w.region)?;
            let years = age - w.onset_age;
            let m = (years / MATURING_YEARS).clamp(0.0, 1.0);
            (depth > 0.0).then_some((kind, depth, m))
        })
        .collect();
    if active.is_empty() {
        return mask;
    }
    let layout = Layout::new(map, anatomy, seed);
    for &i in &map.covered {
        let i = i as usize;
        let mut dark = 0.0f32;
        for &(kind, depth, m) in &active {
            let w = kind.weights(anatomy)[i];
            if w > 0.0 {
                dark += w * depth * layout.profile(kind, map.position[i], m);
            }
        }
        if dark <= 0.0 {
            continue;
        }
        let dark = dark.min(MAX_DEPTH);
        // Wrinkle shadows are slightly bluish-dark: blue loses a little more.
        let c = &mut albedo[i];
        c[0] *= 1.0 - 0.95 * dark;
        c[1] *= 1.0 - dark;
        c[2] *= 1.0 - (1.05 * dark).min(1.0);
        if dark >= VISIBLE_DARKENING {
            mask[i] = 1;
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::super::skin::test_head::{both_maps, test_maps};
    use super::*;

    fn count_in(mask: &[u8], weights: &[f32]) -> usize {
        mask.iter().zip(weights).filter(|(&m, &w)| m == 1 && w > 0.5).count()
    }

    #[test]
    fn schedule_order_and_no_wrinkles_before_onset() {
        let s = wrinkle_schedule();
        let names: Vec<&str> = s.iter().map(|w| w.region.as_str()).collect();
        assert_eq!(names, ["crows_feet", "forehead", "nasolabial", "cheeks"]);
        assert!(s.windows(2).all(|w| w[0].onset_age < w[1].onset_age));

        let (map, anatomy) = test_maps(256);
        let first = s[0].onset_age;
        let mut albedo = vec![[0.5f32; 3]; map.len()];
        let mask = paint_wrinkles(&map, &anatomy, &s, first - 0.5, 3, &mut albedo);
        assert!(mask.iter().all(|&m| m == 0));
        assert!(albedo.iter().all(|&c| c == [0.5; 3]), "albedo changed before onset");
    }

    #[test]
    fn crows_feet_before_forehead_and_area_grows() {
        for (name, map, anatomy) in both_maps(256) {
            eprintln!("{name}");
            regions_appear_in_order(&map, &anatomy);
        }
    }

    fn regions_appear_in_order(map: &TexelMap, anatomy: &Anatomy) {
        let s = wrinkle_schedule();
        let mut previous = 0;
        // Ten years after its onset a region shows lines; the next region, with a
        // later onset, shows none yet.
        for age in [40.0, 48.0, 55.0, 65.0, 75.0, 85.0] {
            let mut albedo = vec![[0.5f32; 3]; map.len()];
            let mask = paint_wrinkles(map, anatomy, &s, age, 11, &mut albedo);
            let total: usize = mask.iter().map(|&m| m as usize).sum();
            assert!(total > previous, "mask area {total} at {age} not above {previous}");
            previous = total;
            let crows = count_in(&mask, &anatomy.crows_feet);
            let forehead = count_in(&mask, &anatomy.forehead);
            let naso = count_in(&mask, &anatomy.nasolabial);
            let cheeks = count_in(&mask, &anatomy.cheeks);
            if age == 40.0 {
                assert!(crows > 0 && forehead == 0, "age 40: crows {crows}, forehead {forehead}");
            }
            if age == 48.0 {
                assert!(forehead > 0 && naso == 0, "age 48: forehead {forehead}, naso {naso}");
            }
            if age == 55.0 {
                assert!(naso > 0 && cheeks == 0, "age 55: naso {naso}, cheeks {cheeks}");
            }
            if age == 65.0 {
                assert!(cheeks > 0, "age 65: no cheek wrinkles");
            }
            // Wrinkles are thin lines, not a blanket over the region.
            let crow_area = anatomy.crows_feet.iter().filter(|&&w| w > 0.5).count();
            assert!(crows * 3 < crow_area, "crow's feet cover {crows} of {crow_area} texels");
        }
    }

    #[test]
    fn darkening_follows_the_depth_schedule() {
        let (map, anatomy) = test_maps(256);
        let s = &wrinkle_schedule()[..1];
        let max_dark = |age: f32| {
            let mut albedo = vec![[0.5f32; 3]; map.len()];
            paint_wrinkles(&map, &anatomy, s, age, 5, &mut albedo);
            albedo.iter().map(|c| 1.0 - c[1] / 0.5).fold(0.0f32, f32::max)
        };
        // Once lines have matured their centres darken by depth·strength (≤ depth).
        let (d60, d65) = (max_dark(60.0), max_dark(65.0));
        let want = s[0].depth_per_year * 5.0;
        assert!(d60 <= depth_at(&s[0], 60.0) + 1e-4);
        assert!(d65 > d60 && (d65 - d60) < want * 1.05 && (d65 - d60) > want * 0.5, "{d60} {d65}");
    }

    #[test]
    fn deterministic_and_seed_dependent() {
        let (map, anatomy) = test_maps(128);
        let s = wrinkle_schedule();
        let paint = |seed| {
            let mut albedo = vec![[0.5f32; 3]; map.len()];
            let m = paint_wrinkles(&map, &anatomy, &s, 70.0, seed, &mut albedo);
            (m, albedo)
        };
        assert_eq!(paint(1), paint(1));
        assert_ne!(paint(1).0, paint(2).0);
    }

    #[test]
    fn line_width_is_resolution_independent() {
        let s = &wrinkle_schedule()[1..2];
        let area_cm2 = |size| {
            let (map, anatomy) = test_maps(size);
            let mut albedo = vec![[0.5f32; 3]; map.len()];
            let mask = paint_wrinkles(&map, &anatomy, s, 70.0, 4, &mut albedo);
            mask.iter().enumerate().filter(|(_, &m)| m == 1).map(|(i, _)| map.cm_per_texel[i].powi(2)).sum::<f32>()
        };
        let (a, b) = (area_cm2(512), area_cm2(1024));
        assert!((a - b).abs() < 0.1 * b, "wrinkle area {a} cm² at 512, {b} cm² at 1024");
    }
}
