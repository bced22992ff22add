//! faceage runtime: load a model and age or rejuvenate the face in a portrait photo
//! (thesis ch. 3: fit, move along the age direction, warp, shade, colour).
//!
//! The public API is small: [`load_model`], [`read_photo`], [`Ager`] (fit once, then
//! [`Ager::age_to`] any number of ages), [`write_png`] and [`contact_sheet`]. The
//! modules below are public for programs that want a single stage (the renderer, the
//! warp-field solver, the landmark fit).
//!
//! Colour is linear RGB inside; [`read_photo`] decodes sRGB (upright, by the EXIF
//! orientation) and [`write_png`] encodes it; [`output::read_photo_file`] also returns
//! the photo's ICC profile and alpha channel, which [`Ager::with_alpha`] moves with the
//! face and [`output::write_png_with`] writes back. Any resolution: the fit and the smooth
//! changes count pixels of a face no larger than [`fit::REFERENCE_SPREAD_PX`]
//! ([`fit::pixel_scale`]), so a 12-megapixel portrait ages like a smaller copy of itself.
//! Memory follows the face more than the photo: besides the model, an [`Ager`] holds the
//! photo (12 bytes per pixel), and [`Ager::age_to`] makes the warped copy and works on
//! the face's window (a 12-megapixel close-up peaks at about 1.2 GB, a 24-megapixel
//! portrait with the face in its middle at about 1.5 GB, and a small face in a
//! 24-megapixel photo at about 0.95 GB, with FG-NET's 219 MB photo model). The warp field
//! is solved on the face's box grown by a face size ([`AgeOptions::warp_solve_margin`]).
//!
//! # Example
//!
//! Age a photo by 30 years and write the result. Here the model is the built-in
//! [`example_model()`] and the photo a flat grey image; a real program calls
//! `load_model("model.faceage")`, `read_photo("photo.png")` and `read_pts("photo.pts")`.
//!
//! ```
//! use faceage::{example_model, example_landmarks, Ager, AgeOptions, LinearImage};
//!
//! let model = example_model();
//! let photo = LinearImage::filled(256, 256, [0.3, 0.2, 0.15]);
//! let landmarks = example_landmarks(&model, 256);
//! let ager = Ager::new(&model, photo, &landmarks, 40.0, AgeOptions::default())?;
//! let older = ager.age_to(70.0)?;
//! assert_eq!((older.image.width, older.image.height), (256, 256));
//! assert!(older.stats.max_displacement_px > 0.5);
//!
//! let dir = std::env::temp_dir().join("faceage-doc-example");
//! std::fs::create_dir_all(&dir).unwrap();
//! faceage::write_png(&dir.join("age_70.png"), &older.image)?;
//!
//! // Each cue can be steered: here the shape moves twice as far per year, and the
//! // colour not at all ([`CueScales`]).
//! let cue_scales = faceage::CueScales { shape: 2.0, colour: 0.0, ..Default::default() };
//! let options = AgeOptions { cue_scales, ..AgeOptions::default() };
//! let photo = LinearImage::filled(256, 256, [0.3, 0.2, 0.15]);
//! let steered = Ager::new(&model, photo, &landmarks, 40.0, options)?.age_to(70.0)?;
//! assert!(steered.stats.max_displacement_px > 1.5 * older.stats.max_displacement_px);
//! # Ok::<(), faceage::AgeError>(())
//! ```

pub mod ageing;
pub mod blur;
mod change_cells;
pub mod details;
mod distance;
pub mod error;
pub mod example_model;
pub mod extract;
pub mod fit;
pub mod fit_photo;
pub mod fit_refine;
pub mod hair;
#[cfg(feature = "auto-landmarks")]
pub mod landmarking;
pub mod model_space;
pub mod output;
mod pixel_window;
pub mod polygon;
pub mod prt;
pub mod render;
pub mod shading;
mod shadow_colour;
pub mod warp;

pub use ageing::{AgeOptions, AgeStats, AgedPhoto, Ager, Components, CueScales, AGE_RANGE, MAX_CUE_SCALE};
pub use error::AgeError;
pub use example_model::{example_landmarks, example_model};
pub use faceage_formats::container::load_model;
pub use faceage_formats::image::LinearImage;
pub use faceage_formats::landmarks::read_pts;
pub use faceage_formats::model::Model;
pub use output::{contact_sheet, read_photo, write_png};
