//! Scan textures (PNG/JPEG sRGB, EXR linear) and label masks (grayscale PNG).

use std::io::{Cursor, Write};
use std::path::Path;

use exr::prelude::{ReadChannels, ReadLayers, SpecificChannels, Vec2, WritableImage};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{DynamicImage, ExtendedColorType, ImageEncoder, ImageFormat};

use super::{create_parent, extension, read_bytes, scan_err};
use crate::container::{write_atomically, FormatError};
use crate::image::{decoded_srgb_to_linear, linear_to_srgb, LinearImage};

fn decode(path: &Path, format: ImageFormat, name: &str) -> Result<DynamicImage, FormatError> {
    let bytes = read_bytes(path)?;
    image::load_from_memory_with_format(&bytes, format)
        .map_err(|e| scan_err(path, format!("cannot decode {name} image: {e}")))
}

/// Loads a scan texture as linear RGB: PNG (8 or 16 bit) and JPEG are sRGB-decoded,
/// EXR is linear already (channels R, G, B). Alpha is ignored; gray is spread to RGB.
pub fn load_texture(path: &Path) -> Result<LinearImage, FormatError> {
    let (format, name) = match extension(path).as_str() {
        "png" => (ImageFormat::Png, "PNG"),
        "jpg" | "jpeg" => (ImageFormat::Jpeg, "JPEG"),
        "exr" => return load_exr(path),
        other => {
            return Err(scan_err(path, format!("unknown texture extension \"{other}\" (expected .png, .jpg or .exr)")))
        }
    };
    // The stored values are sRGB-encoded.
    Ok(decoded_srgb_to_linear(decode(path, format, name)?))
}

fn load_exr(path: &Path) -> Result<LinearImage, FormatError> {
    let bytes = read_bytes(path)?;
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .rgb_channels(
            |size, _| (size.width(), vec![[0f32; 3]; size.width() * size.height()]),
            |(w, px): &mut (usize, Vec<[f32; 3]>), pos: Vec2<usize>, (r, g, b): (f32, f32, f32)| {
                px[pos.y() * *w + pos.x()] = [r, g, b];
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| scan_err(path, format!("cannot decode EXR image: {e}")))?;
    let size = image.layer_data.size;
    let (w, h) = (u32::try_from(size.width()), u32::try_from(size.height()));
    let (Ok(width), Ok(height)) = (w, h) else {
        return Err(scan_err(path, "EXR image is too large"));
    };
    Ok(LinearImage { width, height, pixels: image.layer_data.channel_data.pixels.1 })
}

/// Loads a label mask: a PNG (grayscale; colour is converted to luma), texel > 127
/// → 1 else 0, row-major. It must be `width × height` (the scan's texture size).
pub fn load_mask(path: &Path, width: u32, height: u32) -> Result<Vec<u8>, FormatError> {
    if extension(path) != "png" {
        return Err(scan_err(path, "masks must be PNG files"));
    }
    let img = decode(path, ImageFormat::Png, "PNG")?;
    if (img.width(), img.height()) != (width, height) {
        return Err(scan_err(
            path,
            format!("mask is {}×{} but the scan's texture is {width}×{height}", img.width(), img.height()),
        ));
    }
    Ok(img.into_luma8().into_raw().into_iter().map(|v| u8::from(v > 127)).collect())
}

fn check_image(path: &Path, image: &LinearImage) -> Result<(), FormatError> {
    if image.width == 0 || image.height == 0 {
        return Err(scan_err(path, format!("image is empty ({}×{})", image.width, image.height)));
    }
    if image.pixels.len() as u64 != image.width as u64 * image.height as u64 {
        return Err(scan_err(
            path,
            format!("{} pixels for a {}×{} image", image.pixels.len(), image.width, image.height),
        ));
    }
    if let Some(i) = image.pixels.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(scan_err(path, format!("pixel {i} is not finite: {:?}", image.pixels[i])));
    }
    Ok(())
}

fn png_bytes(
    path: &Path,
    data: &[u8],
    width: u32,
    height: u32,
    color: ExtendedColorType,
) -> Result<Vec<u8>, FormatError> {
    let mut out = Vec::new();
    // Fixed compression and filter settings: same pixels, same bytes.
    PngEncoder::new_with_quality(&mut out, CompressionType::Default, FilterType::Adaptive)
        .write_image(data, width, height, color)
        .map_err(|e| scan_err(path, format!("cannot encode PNG: {e}")))?;
    Ok(out)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    create_parent(path)?;
    write_atomically(path, |w| w.write_all(bytes))
}

/// Writes a linear image as a 16-bit sRGB PNG, atomically; values are clamped to [0, 1].
pub fn write_texture_png(path: &Path, image: &LinearImage) -> Result<(), FormatError> {
    check_image(path, image)?;
    let mut data = Vec::with_capacity(image.pixels.len() * 6);
    for p in &image.pixels {
        for c in p {
            let v = (linear_to_srgb(*c) * 65535.0).round() as u16;
            // PngEncoder takes 16-bit samples in native byte order.
            data.extend_from_slice(&v.to_ne_bytes());
        }
    }
    let bytes = png_bytes(path, &data, image.width, image.height, ExtendedColorType::Rgb16)?;
    write_file(path, &bytes)
}

/// Writes a linear image as an EXR (32-bit float R, G, B), atomically.
pub fn write_texture_exr(path: &Path, image: &LinearImage) -> Result<(), FormatError> {
    check_image(path, image)?;
    let w = image.width as usize;
    let channels = SpecificChannels::rgb(|pos: Vec2<usize>| {
        let p = image.pixels[pos.y() * w + pos.x()];
        (p[0], p[1], p[2])
    });
    let exr_image = exr::prelude::Image::from_channels((w, image.height as usize), channels);
    let mut out = Cursor::new(Vec::new());
    exr_image.write().to_buffered(&mut out).map_err(|e| scan_err(path, format!("cannot encode EXR: {e}")))?;
    write_file(path, &out.into_inner())
}

/// Writes a mask (`width × height` bytes, nonzero = labelled) as an 8-bit gray PNG
/// of 0/255, atomically.
pub fn write_mask_png(path: &Path, width: u32, height: u32, mask: &[u8]) -> Result<(), FormatError> {
    if width == 0 || height == 0 || mask.len() as u64 != width as u64 * height as u64 {
        return Err(scan_err(path, format!("{} mask bytes for a {width}×{height} mask", mask.len())));
    }
    let data: Vec<u8> = mask.iter().map(|&v| if v != 0 { 255 } else { 0 }).collect();
    let bytes = png_bytes(path, &data, width, height, ExtendedColorType::L8)?;
    write_file(path, &bytes)
}
