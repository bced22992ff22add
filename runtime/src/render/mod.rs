//! Software rendering shared by the builder and the runtime: a pinhole camera, a
//! z-buffer rasterizer with perspective-correct barycentrics, vertex normals and
//! Lambertian shading under spherical-harmonics light.

mod camera;
mod raster;
mod sh;

pub use camera::Camera;
pub(crate) use raster::{drawn_box, rasterize_drawn, rasterize_in};
pub use raster::{rasterize, rasterize_uv, Raster, NO_TRIANGLE};
pub use sh::{sh_basis, ShLight, LAMBERT_BAND_FACTORS, SH_COEFFICIENTS};

/// Area-weighted vertex normals (unit length; zero for unreferenced vertices).
pub fn vertex_normals(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut normals = vec![[0.0f32; 3]; positions.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let e1 = sub(b, a);
        let e2 = sub(c, a);
        // The cross product's length is twice the area: this is the area weighting.
        let n = cross(e1, e2);
        for &i in t {
            let acc = &mut normals[i as usize];
            for k in 0..3 {
                acc[k] += n[k];
            }
        }
    }
    for n in &mut normals {
        *n = normalize(*n);
    }
    normals
}

#[inline]
pub(crate) fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub(crate) fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

#[inline]
pub(crate) fn normalize(v: [f32; 3]) -> [f32; 3] {
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if len > 0.0 {
        [v[0] / len, v[1] / len, v[2] / len]
    } else {
        [0.0; 3]
    }
}
