//! The whole-image warp field of §3.3.1: the rendered 2D age displacement is only
//! defined inside the face, so it is extended over the whole photo by solving
//! Laplace's equation (eq 3.7: minimise ∫|∇f|² with f = f* on the face and f = 0 on
//! the image border), and the photo is then warped by it.
//!
//! * [`extend_warp_field`] solves the discrete problem with geometric multigrid
//!   (`laplace`); [`conjugate_gradient_baseline`] solves the same system with plain
//!   CG and serves as the reference in tests and in `examples/laplace_bench.rs`.
//! * [`warp_image`] resamples the photo (`resample`); see there for the sign
//!   convention of a [`DisplacementField`].
//! * [`band_weights`] fades the extended field to zero beyond a band around the face.

mod band;
mod laplace;
mod resample;

pub use band::band_weights;
pub use laplace::{conjugate_gradient_baseline, extend_warp_field, relative_residual};
pub(crate) use resample::sample_field;
pub use resample::warp_image;
pub(crate) use resample::{warp_by, warp_with_alpha_by};

use thiserror::Error;

/// A 2-channel field on the pixel grid, row-major (`index = y * width + x`).
///
/// As a warp field, `(dx, dy)` at pixel `p` is where the surface point seen at `p`
/// in the ORIGINAL photo moves to: it ends up at `p + d(p)` (pixels, x right, y down).
#[derive(Clone, Debug, PartialEq)]
pub struct DisplacementField {
    pub width: u32,
    pub height: u32,
    pub dx: Vec<f32>,
    pub dy: Vec<f32>,
}

impl DisplacementField {
    /// The zero field (no displacement) of the given size.
    pub fn zeros(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self { width, height, dx: vec![0.0; n], dy: vec![0.0; n] }
    }

    /// Number of pixels, `width * height`.
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// True when the grid has no pixels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The displacement at pixel `(x, y)`; `None` outside the grid.
    pub fn get(&self, x: u32, y: u32) -> Option<[f32; 2]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = y as usize * self.width as usize + x as usize;
        Some([*self.dx.get(i)?, *self.dy.get(i)?])
    }

    /// Checks that every value is finite; the error names the first pixel that is not,
    /// at its place in a grid where this field's top-left pixel is `origin`.
    pub(crate) fn check_finite(&self, origin: (usize, usize)) -> Result<(), WarpError> {
        let w = (self.width as usize).max(1);
        for (i, (&dx, &dy)) in self.dx.iter().zip(&self.dy).enumerate() {
            for value in [dx, dy] {
                if !value.is_finite() {
                    let (x, y) = ((origin.0 + i % w) as u32, (origin.1 + i / w) as u32);
                    return Err(WarpError::NonFiniteValue { x, y, value });
                }
            }
        }
        Ok(())
    }

    /// Checks that both channels hold `width * height` values.
    pub fn check_size(&self) -> Result<(), WarpError> {
        let expected = self.len();
        for (what, found) in [("dx", self.dx.len()), ("dy", self.dy.len())] {
            if found != expected {
                return Err(WarpError::SizeMismatch { what, expected, found, width: self.width, height: self.height });
            }
        }
        Ok(())
    }
}

/// Settings of the multigrid Laplace solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaplaceOptions {
    /// Stop when `‖b − A u‖₂ / ‖b‖₂ ≤ tolerance` for each channel (the discrete
    /// residual on the unknown pixels, relative to the residual of the zero field).
    pub tolerance: f32,
    /// Give up with [`WarpError::NotConverged`] after this many multigrid cycles
    /// (the initial full-multigrid pass counts as one).
    pub max_cycles: u32,
}

impl Default for LaplaceOptions {
    fn default() -> Self {
        Self { tolerance: 1e-5, max_cycles: 30 }
    }
}

/// What a solve did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveStats {
    /// Multigrid cycles (FMG pass + V-cycles), or CG iterations for the baseline.
    pub cycles: u32,
    /// Final `‖b − A u‖₂ / ‖b‖₂`, the larger of the two channels, recomputed from
    /// the returned field.
    pub relative_residual: f32,
    /// Wall-clock time of the solve.
    pub seconds: f64,
}

/// Why a warp field could not be extended.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum WarpError {
    #[error("{what} has {found} entries but the {width}×{height} pixel grid needs {expected}")]
    SizeMismatch { what: &'static str, expected: usize, found: usize, width: u32, height: u32 },
    #[error(
        "no pixel of the warp field is marked known: the rendered face does not cover \
         any pixel of the image"
    )]
    NoKnownPixels,
    #[error("the known warp field is not finite ({value}) at pixel ({x}, {y})")]
    NonFiniteValue { x: u32, y: u32, value: f32 },
    #[error(
        "the Laplace solve did not converge: relative residual {relative_residual:.3e} \
         after {cycles} cycles, tolerance {tolerance:.3e}"
    )]
    NotConverged { cycles: u32, relative_residual: f32, tolerance: f32 },
    #[error(
        "the photo is {image_width}×{image_height} pixels but the warp field is \
         {width}×{height}"
    )]
    ImageSizeMismatch { image_width: u32, image_height: u32, width: u32, height: u32 },
}
