//! Pinhole camera with the computer-vision convention: camera looks along +z,
//! image x to the right, image y down, pixel centres at half-integers.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Model space → camera space → pixels: `p_cam = R · p + t`, `x = f · p_cam.x / p_cam.z + cx`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub rotation: Matrix3<f32>,
    pub translation: Vector3<f32>,
    /// Focal length in pixels.
    pub focal: f32,
    /// Principal point in pixels.
    pub principal: [f32; 2],
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// A camera in front of a model whose face looks along +z with y up, at `distance`
    /// model units from the origin, with the given focal length in pixels.
    pub fn frontal(distance: f32, focal: f32, width: u32, height: u32) -> Self {
        // Flip y (image y points down) and z (the camera looks towards −z of the model).
        let rotation = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        Self {
            rotation,
            translation: Vector3::new(0.0, 0.0, distance),
            focal,
            principal: [width as f32 * 0.5, height as f32 * 0.5],
            width,
            height,
        }
    }

    /// Camera-space position of a model-space point.
    #[inline]
    pub fn to_camera(&self, p: [f32; 3]) -> Vector3<f32> {
        self.rotation * Vector3::new(p[0], p[1], p[2]) + self.translation
    }

    /// Pixel coordinates and camera depth `[x, y, z]` of a model-space point.
    #[inline]
    pub fn project(&self, p: [f32; 3]) -> [f32; 3] {
        let c = self.to_camera(p);
        let inv_z = 1.0 / c.z;
        [self.focal * c.x * inv_z + self.principal[0], self.focal * c.y * inv_z + self.principal[1], c.z]
    }

    /// Projects every point (see [`Camera::project`]).
    pub fn project_all(&self, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
        points.iter().map(|&p| self.project(p)).collect()
    }

    /// Rotates a model-space direction (e.g. a normal) into camera space.
    #[inline]
    pub fn rotate(&self, d: [f32; 3]) -> [f32; 3] {
        let v = self.rotation * Vector3::new(d[0], d[1], d[2]);
        [v.x, v.y, v.z]
    }
}
