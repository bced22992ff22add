//! How the phantom's face shape ages: the ground-truth shape change per year that the
//! builder's age regression must recover.
//!
//! Per year, as in real faces: the cheeks and jowls sag (down and slightly out), the
//! naso-labial folds deepen, the eye sockets hollow and the upper lids droop, the nose
//! lengthens and its tip drops, and the lips thin. Over 50 years the sagging areas move
//! by about 1–1.5 cm, and the broad changes (lower-face descent and widening, flatter
//! fat pads and temples, lower brows) give ageing about a tenth of the population's
//! shape variance: the error of an age direction estimated from n scans scales as
//! (identity RMS) / (age-signal RMS · √n), so this is what lets 100 scans pin the
//! direction down to a cosine ≥ 0.95.
//!
//! The direction is orthogonal to the six rigid motions: the builder aligns every scan
//! by Procrustes before any statistics, which removes whatever rigid part ageing had,
//! so only the non-rigid remainder is recoverable (and is what the truth must state).

use super::head::{bump, g, ReferenceHead};
use super::identity::{orthonormalise, project_out, rigid_motions, IdentityModes};
use faceage::render::vertex_normals;

/// The age of the reference head itself (years).
pub const REFERENCE_AGE: f32 = 50.0;

/// Overall strength of shape ageing relative to the amplitudes written below.
const AGE_EFFECT: f32 = 1.8;

/// Shape change per year (cm), `3 × vertex_count`, x0 y0 z0 x1 …
pub fn age_shape_per_year(head: &ReferenceHead) -> Vec<f32> {
    let p = &head.positions;
    let normals = vertex_normals(p, &head.mesh.triangles);
    // The amplitudes below are 50-year changes (cm); AGE_EFFECT scales them all.
    let per_year = AGE_EFFECT / 50.0;
    let mut out = vec![0.0f64; 3 * p.len()];
    for (v, (q, n)) in p.iter().zip(&normals).enumerate() {
        // Only the face front ages in shape; the fade keeps the field smooth.
        let front = ((n[2] - 0.05) / 0.4).clamp(0.0, 1.0) * if q[2] > 2.0 { 1.0 } else { 0.0 };
        if front == 0.0 {
            continue;
        }
        let (x, y) = (q[0], q[1]);
        let (xa, side) = (x.abs(), x.signum());
        let mut d = [0.0f32; 3];
        let mut add = |w: f32, dir: [f32; 3]| {
            for k in 0..3 {
                d[k] += w * dir[k];
            }
        };
        // Cheek and jowl sagging: down, slightly out (lateral and forward).
        let cheeks = bump(xa, y, 4.0, -3.3, 1.6, 1.8);
        add(0.75 * cheeks, [0.15 * side, -1.0, 0.15]);
        let jowls = bump(xa, y, 4.3, -8.0, 1.8, 1.7);
        add(0.95 * jowls, [0.25 * side, -1.0, 0.1]);
        // Deeper naso-labial folds: into the face (−z) along the fold line. Not along the
        // vertex normal: on the groove's walls the normals face each other, so younger
        // faces (the field runs backwards below the reference age) pushed the walls
        // through each other and 58 of 150 default scans, 27 of the 28 under 30, had
        // enclosed fold vertices. A z displacement keeps the face front a height field.
        let (p0, p1) = ([1.55f32, -4.3f32], [3.0f32, -7.9f32]);
        let seg = [p1[0] - p0[0], p1[1] - p0[1]];
        let len2 = seg[0] * seg[0] + seg[1] * seg[1];
        let s = (((xa - p0[0]) * seg[0] + (y - p0[1]) * seg[1]) / len2).clamp(0.0, 1.0);
        let dist = ((xa - p0[0] - s * seg[0]).powi(2) + (y - p0[1] - s * seg[1]).powi(2)).sqrt();
        // Wide enough (7 mm) that the photo warp stays invertible: a narrower, deeper
        // crease folds the image over itself.
        let fold = g(dist / 0.7) * (1.0 - 0.5 * (2.0 * s - 1.0).powi(2));
        add(0.3 * fold, [0.0, 0.0, -1.0]);
        // Deeper eye sockets (the rim of the orbit) and drooping upper lids.
        let socket = bump(xa, y, 3.15, 0.0, 1.8, 1.4) * (1.0 - bump(xa, y, 3.15, 0.0, 1.0, 0.5));
        add(0.25 * socket, [0.0, 0.0, -1.0]);
        let upper_lid = bump(xa, y, 3.15, 0.75, 1.3, 0.35);
        add(0.15 * upper_lid, [0.0, -1.0, -0.3]);
        // The nose lengthens and its tip drops.
        let tip = bump(xa, y, 0.0, -4.0, 1.3, 1.0);
        add(0.22 * tip, [0.0, -1.0, -0.15]);
        // Thinner lips: the vermilion flattens and narrows towards the mouth line.
        // Broad changes, which carry most of ageing's share of shape variance: the
        // soft tissue of the lower face descends (more the lower it sits, so it is
        // a stretch, not a translation that alignment would absorb), the lower face
        // widens, the mid-face fat pads and the temples flatten, the brows drop.
        let below_eyes = ((-y - 1.0) / 9.0).clamp(0.0, 1.2);
        add(0.55 * below_eyes * below_eyes, [0.0, -1.0, 0.0]);
        let lower_face = bump(xa, y, 5.0, -6.5, 2.5, 3.0);
        add(0.35 * lower_face, [side, 0.0, 0.0]);
        let fat_pads = bump(xa, y, 3.0, -2.5, 2.0, 1.8);
        add(0.3 * fat_pads, [0.0, -0.3, -1.0]);
        let temples = bump(xa, y, 6.0, 2.5, 1.2, 1.8);
        add(0.2 * temples, [-side, 0.0, -0.3]);
        let brows = bump(xa, y, 3.0, 2.2, 2.2, 0.8);
        add(0.2 * brows, [0.0, -1.0, 0.0]);
        let upper = bump(xa, y, 0.0, -6.65, 2.0, 0.35);
        let lower = bump(xa, y, 0.0, -7.4, 2.0, 0.4);
        add(0.12 * upper, [0.0, -0.6, -1.0]);
        add(0.15 * lower, [0.0, 0.6, -1.0]);
        for k in 0..3 {
            out[3 * v + k] = (front * d[k] * per_year) as f64;
        }
    }
    let basis = orthonormalise(rigid_motions(p));
    project_out(&mut out, &basis);
    out.into_iter().map(|x| x as f32).collect()
}

/// A subject's shape: the reference, plus its identity, plus its ageing relative to
/// [`REFERENCE_AGE`]. Missing coefficients count as zero; extra ones are ignored.
pub fn subject_shape(
    head: &ReferenceHead,
    identity: &IdentityModes,
    coefficients: &[f32],
    age_shape_per_year: &[f32],
    biological_age: f32,
) -> Vec<[f32; 3]> {
    let years = biological_age - REFERENCE_AGE;
    let mut out = head.positions.clone();
    for (v, q) in out.iter_mut().enumerate() {
        for (k, c) in q.iter_mut().enumerate() {
            let i = 3 * v + k;
            let mut d = years * age_shape_per_year.get(i).copied().unwrap_or(0.0);
            for (mode, &a) in identity.modes.iter().zip(coefficients) {
                d += a * mode.get(i).copied().unwrap_or(0.0);
            }
            *c += d;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::phantom::head::reference_head;
    use crate::phantom::identity::identity_modes;

    fn region<'a>(head: &'a ReferenceHead, name: &str) -> &'a [u32] {
        &head.mesh.regions.iter().find(|r| r.name == name).unwrap().vertices
    }

    #[test]
    fn fifty_years_sag_the_jowls_by_millimetres() {
        let head = reference_head();
        let age = age_shape_per_year(&head);
        let old = subject_shape(&head, &IdentityModes { modes: vec![] }, &[], &age, REFERENCE_AGE + 50.0);
        let jowls = region(&head, "jowls");
        let dy =
            jowls.iter().map(|&v| old[v as usize][1] - head.positions[v as usize][1]).sum::<f32>() / jowls.len() as f32;
        eprintln!("jowls: mean dy over 50 years {dy} cm");
        assert!((-2.0..=-0.5).contains(&dy), "jowls move by {dy} cm in 50 years");
        let cheeks = region(&head, "cheeks");
        let dy = cheeks.iter().map(|&v| old[v as usize][1] - head.positions[v as usize][1]).sum::<f32>()
            / cheeks.len() as f32;
        eprintln!("cheeks: mean dy over 50 years {dy} cm");
        assert!(dy < -0.2, "cheeks move by {dy} cm in 50 years");
        // The forehead hardly changes shape.
        let forehead = region(&head, "forehead");
        let max = forehead
            .iter()
            .map(|&v| {
                let (a, b) = (old[v as usize], head.positions[v as usize]);
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .fold(0.0f32, f32::max);
        assert!(max < 0.35, "forehead moves by {max} cm");
    }

    #[test]
    fn ageing_is_not_rigid_and_identity_is_orthogonal_to_it() {
        let head = reference_head();
        let age = age_shape_per_year(&head);
        let a64: Vec<f64> = age.iter().map(|&x| x as f64).collect();
        let na = a64.iter().map(|x| x * x).sum::<f64>().sqrt();
        for r in rigid_motions(&head.positions) {
            let c = a64.iter().zip(&r).map(|(x, y)| x * y).sum::<f64>()
                / (na * r.iter().map(|x| x * x).sum::<f64>().sqrt());
            assert!(c.abs() < 1e-4, "age direction has a rigid part: cos {c}");
        }
        let modes = identity_modes(&head, 4, 5, &[&age]);
        for m in &modes.modes {
            let c = m.iter().zip(&a64).map(|(&x, y)| x as f64 * y).sum::<f64>()
                / (na * m.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt());
            assert!(c.abs() < 1e-4, "identity mode correlates with age: cos {c}");
        }
    }

    #[test]
    fn subject_shape_adds_identity_and_age() {
        let head = reference_head();
        let age = age_shape_per_year(&head);
        let modes = identity_modes(&head, 2, 9, &[&age]);
        let s = subject_shape(&head, &modes, &[1.5, -0.5], &age, 70.0);
        let v = head.mesh.landmarks[8] as usize;
        for k in 0..3 {
            let expect = head.positions[v][k]
                + 1.5 * modes.modes[0][3 * v + k]
                + -0.5 * modes.modes[1][3 * v + k]
                + 20.0 * age[3 * v + k];
            assert!((s[v][k] - expect).abs() < 1e-5);
        }
        let same = subject_shape(&head, &modes, &[], &age, REFERENCE_AGE);
        assert_eq!(same, head.positions);
    }

    #[test]
    #[ignore = "writes /tmp/head_old.png and /tmp/head_subject.png for a visual check"]
    fn render_aged_head() {
        let head = reference_head();
        let age = age_shape_per_year(&head);
        let old = subject_shape(&head, &IdentityModes { modes: vec![] }, &[], &age, 100.0);
        crate::phantom::head::tests::render_png(&head.mesh, &old, 0.5, "/tmp/head_old.png");
        let modes = identity_modes(&head, 12, 1, &[&age]);
        let c = [1.5f32, -1.2, 1.0, 0.8, -1.0, 1.0, 0.5, -0.7, 1.0, 0.6, -0.5, 0.5];
        let subject = subject_shape(&head, &modes, &c, &age, 30.0);
        crate::phantom::head::tests::render_png(&head.mesh, &subject, 0.0, "/tmp/head_subject.png");
    }
}
