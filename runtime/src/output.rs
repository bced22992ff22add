//! The edges of the pipeline: photos in (sRGB → linear), PNGs out (linear → sRGB,
//! written atomically) and the contact sheet of an age series.

use std::path::Path;

use faceage_formats::container::write_atomically;
use faceage_formats::image::{decoded_srgb_to_linear, linear_to_srgb, LinearImage};

use rayon::prelude::*;

use crate::AgeError;

/// Reads a photo (PNG, JPEG, TIFF, WebP, BMP or GIF; 8 or 16 bit) into linear RGB, upright.
///
/// A camera's EXIF orientation tag is applied, so the pixels are the photo as a viewer
/// shows it (a phone's portrait JPEG is stored sideways); landmark files refer to this
/// upright image, and the aged outputs are written upright.
pub fn read_photo(path: &Path) -> Result<LinearImage, AgeError> {
    read_photo_file(path).map(|photo| photo.image)
}

/// A photo as read by [`read_photo_file`].
#[derive(Clone, Debug, PartialEq)]
pub struct Photo {
    /// The pixels in linear RGB, upright.
    pub image: LinearImage,
    /// The ICC colour profile the file embeds, as stored (`None` when it has none).
    pub colour_profile: Option<Vec<u8>>,
    /// The alpha channel, 0–1 per pixel in the image's order (`None` when the file has
    /// none or every pixel is opaque).
    pub alpha: Option<Vec<f32>>,
    /// The file stores more than 8 bits per sample (a 16-bit PNG or TIFF, a float TIFF):
    /// [`Photo::extras`] then asks for 16-bit PNGs.
    pub deep: bool,
}

impl Photo {
    /// What the aged PNGs of this photo keep of it (see [`write_png_with`]).
    pub fn extras(&self) -> PhotoExtras<'_> {
        PhotoExtras {
            colour_profile: self.colour_profile.as_deref(),
            alpha: self.alpha.as_deref(),
            deep: self.deep,
            description: None,
        }
    }
}

/// What a PNG written by [`write_png_with`] keeps of its photo besides the colour.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PhotoExtras<'a> {
    /// The ICC colour profile to embed (see [`read_photo_file`]).
    pub colour_profile: Option<&'a [u8]>,
    /// The alpha channel (0–1 per pixel): the PNG is then RGBA.
    pub alpha: Option<&'a [f32]>,
    /// Write 16 bits per sample instead of 8.
    pub deep: bool,
    /// Written as the PNG's `Description` text (an iTXt chunk, UTF-8), e.g. to mark an
    /// aged photo as made by faceage and how.
    pub description: Option<&'a str>,
}

/// [`read_photo`], and what the file holds besides the colour, for [`write_png_with`] to
/// write into the aged PNGs:
/// - the ICC colour profile it embeds (a phone's Display P3, a camera's Adobe RGB). The
///   pixels are taken in the photo's own RGB with the sRGB transfer curve, which is
///   Display P3's too (Adobe RGB's gamma 2.2 lies close): an unchanged pixel is written
///   back as it was read, and a viewer shows the outputs in the photo's colours instead
///   of taking them for sRGB;
/// - its alpha channel (a cut-out portrait), which [`crate::Ager::with_alpha`] moves
///   with the face;
/// - whether it stores more than 8 bits per sample, so that a 16-bit photo's outputs
///   are 16-bit too.
pub fn read_photo_file(path: &Path) -> Result<Photo, AgeError> {
    let photo_error = |message: String| AgeError::Photo { path: path.to_path_buf(), message };
    let bytes = std::fs::read(path).map_err(|e| photo_error(e.to_string()))?;
    if jpeg_is_cut_off(&bytes) {
        return Err(photo_error(format!(
            "the JPEG is cut off: its {} bytes end before the image's end-of-image marker",
            bytes.len()
        )));
    }
    let (decoded, colour_profile) = decode_upright(&bytes).map_err(|e| photo_error(e.to_string()))?;
    if decoded.width() == 0 || decoded.height() == 0 {
        return Err(photo_error("the image is empty".into()));
    }
    let alpha = alpha_channel(&decoded);
    let deep = decoded.color().bytes_per_pixel() > decoded.color().channel_count();
    Ok(Photo { image: decoded_srgb_to_linear(decoded), colour_profile, alpha, deep })
}

/// The decoded image's alpha channel scaled to 0–1, unless it has none or every pixel
/// is opaque.
fn alpha_channel(decoded: &image::DynamicImage) -> Option<Vec<f32>> {
    use image::DynamicImage as D;
    fn scaled<T: Copy + Into<f32>>(samples: &[T], channels: usize, max: f32) -> Vec<f32> {
        samples.chunks_exact(channels).map(|p| p[channels - 1].into() / max).collect()
    }
    let alpha = match decoded {
        D::ImageLumaA8(im) => scaled(im.as_raw(), 2, 255.0),
        D::ImageRgba8(im) => scaled(im.as_raw(), 4, 255.0),
        D::ImageLumaA16(im) => scaled(im.as_raw(), 2, 65535.0),
        D::ImageRgba16(im) => scaled(im.as_raw(), 4, 65535.0),
        D::ImageRgba32F(im) => scaled(im.as_raw(), 4, 1.0).into_iter().map(|a| a.clamp(0.0, 1.0)).collect(),
        _ => return None,
    };
    alpha.iter().any(|&a| a < 1.0).then_some(alpha)
}

/// Whether `bytes` start like a JPEG but lack the end-of-image marker (FF D9) after the
/// main image's first scan. The JPEG decoder fills the rows of a cut-off file with grey
/// without an error; a face half grey would be aged (or not found) in silence. The
/// marker segments are walked to that scan, so a thumbnail in the EXIF segment, which has
/// its own end marker, does not count; data after the end marker (a camera's trailer) is
/// allowed.
fn jpeg_is_cut_off(bytes: &[u8]) -> bool {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return false;
    }
    let mut i = 2;
    while i + 4 <= bytes.len() {
        match (bytes[i], bytes[i + 1]) {
            // Not a marker: malformed, which the decoder reports better.
            (b, _) if b != 0xFF => return false,
            // Fill byte before a marker.
            (_, 0xFF) => i += 1,
            (_, marker) => {
                let length = u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]) as usize;
                if marker == 0xDA {
                    let data = bytes.get(i + 2 + length..).unwrap_or(&[]);
                    return !data.windows(2).any(|w| w == [0xFF, 0xD9]);
                }
                i += 2 + length;
            }
        }
    }
    // The file ends before its first scan.
    true
}

/// Decodes an image, applies its EXIF orientation (a missing or unreadable tag leaves the
/// pixels as stored) and returns its ICC profile (an unreadable one counts as none).
fn decode_upright(bytes: &[u8]) -> image::ImageResult<(image::DynamicImage, Option<Vec<u8>>)> {
    use image::ImageDecoder;
    let mut decoder = image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format()?.into_decoder()?;
    let orientation = decoder.orientation().unwrap_or(image::metadata::Orientation::NoTransforms);
    let profile = decoder.icc_profile().ok().flatten().filter(|p| !p.is_empty());
    let mut decoded = image::DynamicImage::from_decoder(decoder)?;
    decoded.apply_orientation(orientation);
    Ok((decoded, profile))
}

/// Encodes a linear image as an 8-bit sRGB PNG in memory.
pub fn encode_png(image: &LinearImage) -> Result<Vec<u8>, AgeError> {
    encode_png_with(image, PhotoExtras::default())
}

/// Encodes a linear image as a PNG in memory, with the sRGB transfer curve, 8 bits per
/// sample (16 when the extras say `deep`), the extras' ICC profile embedded, their alpha
/// channel (RGBA) and their description (an uncompressed iTXt `Description`) when given.
pub fn encode_png_with(image: &LinearImage, extras: PhotoExtras) -> Result<Vec<u8>, AgeError> {
    let n = image.width as usize * image.height as usize;
    if image.pixels.len() != n || extras.alpha.is_some_and(|a| a.len() != n) {
        return Err(AgeError::Invalid(format!(
            "image or alpha buffer does not hold {}×{} pixels",
            image.width, image.height
        )));
    }
    let channels = if extras.alpha.is_some() { 4 } else { 3 };
    let (bytes, depth) = if extras.deep {
        // PNG stores 16-bit samples big-endian: encoded so, the encoder needs no copy.
        let bytes = encoded_samples(image, extras.alpha, channels, |v| ((v * 65535.0 + 0.5) as u16).to_be_bytes());
        (bytes, png::BitDepth::Sixteen)
    } else {
        (encoded_samples(image, extras.alpha, channels, |v| [(v * 255.0 + 0.5) as u8]), png::BitDepth::Eight)
    };
    let failed = |e: png::EncodingError| AgeError::Invalid(format!("cannot encode PNG: {e}"));
    let mut info = png::Info::with_size(image.width, image.height);
    info.icc_profile = extras.colour_profile.map(std::borrow::Cow::Borrowed);
    let mut out = Vec::new();
    let mut encoder = png::Encoder::with_info(&mut out, info).map_err(failed)?;
    encoder.set_color(if channels == 4 { png::ColorType::Rgba } else { png::ColorType::Rgb });
    encoder.set_depth(depth);
    // The image crate's defaults, which faceage's PNGs were written with before.
    encoder.set_compression(png::Compression::Fast);
    encoder.set_filter(png::Filter::Adaptive);
    if let Some(text) = extras.description {
        encoder.add_itxt_chunk("Description".into(), text.into()).map_err(failed)?;
    }
    let mut writer = encoder.write_header().map_err(failed)?;
    writer.write_image_data(&bytes).map_err(failed)?;
    writer.finish().map_err(failed)?;
    Ok(out)
}

/// The `Description` text of a PNG's bytes (an uncompressed iTXt or a tEXt chunk), as
/// [`encode_png_with`] writes it; `None` when it has none or is not a PNG. Tells whether
/// and how faceage made an image.
pub fn png_description(png: &[u8]) -> Option<String> {
    if !png.starts_with(b"\x89PNG\r\n\x1a\n") {
        return None;
    }
    let mut at = 8;
    while at + 12 <= png.len() {
        let length = u32::from_be_bytes(png[at..at + 4].try_into().ok()?) as usize;
        let data = png.get(at + 8..at + 8 + length)?;
        let text = match &png[at + 4..at + 8] {
            b"iTXt" => data.strip_prefix(b"Description\0\0\0").and_then(|rest| {
                // The empty language tag and translated keyword.
                let rest = rest.get(rest.iter().position(|&b| b == 0)? + 1..)?;
                rest.get(rest.iter().position(|&b| b == 0)? + 1..)
            }),
            b"tEXt" => data.strip_prefix(b"Description\0"),
            _ => None,
        };
        if let Some(text) = text {
            return String::from_utf8(text.to_vec()).ok();
        }
        at += 12 + length;
    }
    None
}

/// The image's samples encoded with the sRGB curve, then `quantise`d (0–1 to the
/// sample's range, as its `N` bytes), `channels` per pixel: RGB, and the alpha (linear) as
/// the fourth.
fn encoded_samples<const N: usize>(
    image: &LinearImage,
    alpha: Option<&[f32]>,
    channels: usize,
    quantise: impl Fn(f32) -> [u8; N] + Sync,
) -> Vec<u8> {
    // In parallel: the transfer function per sample is most of a 12-MP photo's encoding.
    let mut bytes = vec![0u8; image.pixels.len() * channels * N];
    bytes.par_chunks_mut(channels * N).zip(&image.pixels).enumerate().for_each(|(i, (out, p))| {
        let mut samples = out.chunks_exact_mut(N);
        // The pixel's three values first: zip stops at them without taking the alpha's bytes.
        for (&v, o) in p.iter().zip(samples.by_ref()) {
            o.copy_from_slice(&quantise(linear_to_srgb(v)));
        }
        if let (Some(alpha), Some(o)) = (alpha, samples.next()) {
            o.copy_from_slice(&quantise(alpha[i].clamp(0.0, 1.0)));
        }
    });
    bytes
}

/// Writes `image` as an sRGB PNG; the file appears complete or not at all.
pub fn write_png(path: &Path, image: &LinearImage) -> Result<(), AgeError> {
    write_png_with(path, image, PhotoExtras::default())
}

/// [`write_png`] with the photo's ICC profile, alpha channel and depth (see
/// [`read_photo_file`]).
pub fn write_png_with(path: &Path, image: &LinearImage, extras: PhotoExtras) -> Result<(), AgeError> {
    let png = encode_png_with(image, extras)?;
    write_atomically(path, |w| std::io::Write::write_all(w, &png))
        .map_err(|e| AgeError::Output { path: path.to_path_buf(), message: e.to_string() })
}

/// Encodes the series as a looping animated GIF, each frame shown `frame_ms`
/// milliseconds (GIF's 256-colour palette per frame is enough for a preview), with
/// `comment` (e.g. that faceage made it, see [`gif_comment`]) in a comment extension.
pub fn encode_gif(frames: &[&LinearImage], frame_ms: u32, comment: Option<&str>) -> Result<Vec<u8>, AgeError> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let failed = |e: String| AgeError::Invalid(format!("cannot encode GIF: {e}"));
    let mut out = Vec::new();
    {
        let mut encoder = GifEncoder::new_with_speed(&mut out, 10);
        encoder.set_repeat(Repeat::Infinite).map_err(|e| failed(e.to_string()))?;
        for frame in frames {
            let mut rgba = Vec::with_capacity(frame.pixels.len() * 4);
            for p in &frame.pixels {
                rgba.extend(p.map(|v| (linear_to_srgb(v) * 255.0 + 0.5) as u8));
                rgba.push(255);
            }
            let buffer = image::RgbaImage::from_raw(frame.width, frame.height, rgba)
                .ok_or_else(|| failed("a frame buffer has the wrong size".into()))?;
            let delay = image::Delay::from_numer_denom_ms(frame_ms, 1);
            encoder.encode_frame(image::Frame::from_parts(buffer, 0, 0, delay)).map_err(|e| failed(e.to_string()))?;
        }
    }
    if let Some(text) = comment {
        insert_gif_comment(&mut out, text).map_err(failed)?;
    }
    Ok(out)
}

/// Puts a comment extension holding `text` after the GIF's leading application
/// extensions (the loop count), before its first frame, where readers that stop at the
/// frames (PIL) find it; the image crate's encoder writes no comment.
fn insert_gif_comment(gif: &mut Vec<u8>, text: &str) -> Result<(), String> {
    let malformed = || "the encoder's GIF is malformed".to_string();
    let mut at = gif_first_block(gif).ok_or_else(malformed)?;
    loop {
        let block = gif_block(gif, at).ok_or_else(malformed)?;
        if block.kind != GifBlockKind::Extension(GIF_APPLICATION_LABEL) {
            break;
        }
        at = block.end;
    }
    let mut comment = vec![GIF_EXTENSION, GIF_COMMENT_LABEL];
    // Data sub-blocks of at most 255 bytes, each after its length, then an empty one.
    for block in text.as_bytes().chunks(255) {
        comment.push(block.len() as u8);
        comment.extend(block);
    }
    comment.push(0);
    gif.splice(at..at, comment);
    Ok(())
}

const GIF_EXTENSION: u8 = 0x21;
const GIF_COMMENT_LABEL: u8 = 0xFE;
const GIF_APPLICATION_LABEL: u8 = 0xFF;
const GIF_IMAGE: u8 = 0x2C;
const GIF_TRAILER: u8 = 0x3B;

/// The first comment of a GIF's bytes (UTF-8), as [`encode_gif`] writes it; `None` when
/// it has none or the bytes are not a well-formed GIF. Tells whether and how faceage made
/// an animation.
pub fn gif_comment(gif: &[u8]) -> Option<String> {
    let mut at = gif_first_block(gif)?;
    loop {
        let block = gif_block(gif, at)?;
        match block.kind {
            GifBlockKind::Extension(GIF_COMMENT_LABEL) => return String::from_utf8(block.data).ok(),
            GifBlockKind::Trailer => return None,
            _ => at = block.end,
        }
    }
}

/// What a GIF block is, by its first byte (and an extension's label).
#[derive(Debug, PartialEq)]
enum GifBlockKind {
    Extension(u8),
    Image,
    Trailer,
}

/// A GIF block: its kind, where the next one starts, and an extension's data sub-blocks'
/// bytes joined (an image's compressed data is skipped, not kept).
struct GifBlock {
    kind: GifBlockKind,
    end: usize,
    data: Vec<u8>,
}

/// A colour table's size from its packed field: present when bit 7 is set, 3 × 2^(n+1)
/// bytes for the low three bits n.
fn gif_colour_table_size(packed: u8) -> usize {
    if packed & 0x80 != 0 {
        3 << ((packed & 7) + 1)
    } else {
        0
    }
}

/// Where a GIF's first block starts: after the header (6 bytes), the logical screen
/// descriptor (7) and the global colour table. `None` when the bytes are not a GIF.
fn gif_first_block(gif: &[u8]) -> Option<usize> {
    let is_gif = gif.starts_with(b"GIF87a") || gif.starts_with(b"GIF89a");
    is_gif.then_some(13 + gif_colour_table_size(*gif.get(10)?))
}

/// The GIF block at `at`; `None` when the bytes end inside it or it is none.
fn gif_block(gif: &[u8], at: usize) -> Option<GifBlock> {
    let (kind, sub_blocks_at) = match *gif.get(at)? {
        GIF_EXTENSION => (GifBlockKind::Extension(*gif.get(at + 1)?), at + 2),
        // The image descriptor (10 bytes), its local colour table, the LZW code size.
        GIF_IMAGE => (GifBlockKind::Image, at + 10 + gif_colour_table_size(*gif.get(at + 9)?) + 1),
        GIF_TRAILER => return Some(GifBlock { kind: GifBlockKind::Trailer, end: at + 1, data: Vec::new() }),
        _ => return None,
    };
    let keep_data = matches!(kind, GifBlockKind::Extension(_));
    let (mut end, mut data) = (sub_blocks_at, Vec::new());
    loop {
        let length = *gif.get(end)? as usize;
        end += 1;
        if length == 0 {
            return Some(GifBlock { kind, end, data });
        }
        let sub_block = gif.get(end..end + length)?;
        if keep_data {
            data.extend(sub_block);
        }
        end += length;
    }
}

/// Writes the series as an animated GIF with `comment` (see [`encode_gif`]), atomically.
pub fn write_gif(path: &Path, frames: &[&LinearImage], frame_ms: u32, comment: Option<&str>) -> Result<(), AgeError> {
    let gif = encode_gif(frames, frame_ms, comment)?;
    write_atomically(path, |w| std::io::Write::write_all(w, &gif))
        .map_err(|e| AgeError::Output { path: path.to_path_buf(), message: e.to_string() })
}

/// The series side by side, each scaled to `cell_height` pixels high, with its age
/// printed underneath.
///
/// Images already reduced with [`contact_sheet_cell`] are placed as they are, so a series
/// can keep its cells instead of its full-size images.
pub fn contact_sheet(images: &[(f32, &LinearImage)], cell_height: u32) -> LinearImage {
    const LABEL_HEIGHT: u32 = 28;
    const GAP: u32 = 8;
    let cells: Vec<(f32, LinearImage)> =
        images.iter().map(|(age, img)| (*age, contact_sheet_cell(img, cell_height))).collect();
    let width = cells.iter().map(|(_, c)| c.width + GAP).sum::<u32>() + GAP;
    let height = cell_height + LABEL_HEIGHT + 2 * GAP;
    let mut sheet = LinearImage::filled(width.max(1), height, [1.0; 3]);
    let mut x0 = GAP;
    for (age, cell) in &cells {
        for y in 0..cell.height {
            for x in 0..cell.width {
                sheet.set(x0 + x, GAP + y, cell.get(x, y));
            }
        }
        let label = format!("{}", age.round() as i32);
        let scale = 3;
        let text_width = label.len() as u32 * 6 * scale;
        let tx = x0 + cell.width.saturating_sub(text_width) / 2;
        draw_text(&mut sheet, &label, tx, GAP + cell_height + 4, scale);
        x0 += cell.width + GAP;
    }
    sheet
}

/// `image` scaled to `cell_height` pixels high, as [`contact_sheet`] places it.
pub fn contact_sheet_cell(image: &LinearImage, cell_height: u32) -> LinearImage {
    let width = ((image.width as f32 * cell_height as f32 / image.height.max(1) as f32).round() as u32).max(1);
    image.resized(width, cell_height)
}

/// 5×7 bitmaps of the digits and '-', one row per byte, bit 4 = leftmost column.
const DIGITS: [[u8; 7]; 11] = [
    [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
    [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
    [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
    [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
    [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
    [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
    [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
    [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
    [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
    [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
    [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
];

fn draw_text(image: &mut LinearImage, text: &str, x0: u32, y0: u32, scale: u32) {
    for (i, ch) in text.chars().enumerate() {
        let glyph = match ch {
            '0'..='9' => DIGITS[ch as usize - '0' as usize],
            '-' => DIGITS[10],
            _ => continue,
        };
        let gx = x0 + i as u32 * 6 * scale;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..5u32 {
                if bits & (0x10 >> col) == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let (x, y) = (gx + col * scale + dx, y0 + row as u32 * scale + dy);
                        if x < image.width && y < image.height {
                            image.set(x, y, [0.0; 3]);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faceage_formats::image::srgb_to_linear;

    #[test]
    fn every_sample_depth_and_layout_decodes_by_the_srgb_transfer_function() {
        let dir = tempfile::tempdir().unwrap();
        let grey: Vec<u8> = (0..=255).collect();
        let grey16: Vec<u16> = (0..256).map(|i| (i * 257) as u16).collect();
        let expected: Vec<f32> = (0..=255).map(|v| srgb_to_linear(v as f32 / 255.0)).collect();
        let images = [
            ("grey8.png", image::DynamicImage::ImageLuma8(image::GrayImage::from_raw(16, 16, grey.clone()).unwrap())),
            (
                "grey16.png",
                image::DynamicImage::ImageLuma16(image::ImageBuffer::from_raw(16, 16, grey16.clone()).unwrap()),
            ),
            (
                "rgb8.png",
                image::DynamicImage::ImageRgb8(
                    image::RgbImage::from_raw(16, 16, grey.iter().flat_map(|&v| [v, v, v]).collect()).unwrap(),
                ),
            ),
            (
                "rgba16.png",
                image::DynamicImage::ImageRgba16(
                    image::ImageBuffer::from_raw(16, 16, grey16.iter().flat_map(|&v| [v, v, v, 9]).collect()).unwrap(),
                ),
            ),
            // Scans and stimuli also come as TIFF (16 bit), BMP and (lossless) WebP.
            (
                "rgb16.tiff",
                image::DynamicImage::ImageRgb16(
                    image::ImageBuffer::from_raw(16, 16, grey16.iter().flat_map(|&v| [v, v, v]).collect()).unwrap(),
                ),
            ),
            ("grey8.tiff", image::DynamicImage::ImageLuma8(image::GrayImage::from_raw(16, 16, grey.clone()).unwrap())),
            (
                "rgb8.bmp",
                image::DynamicImage::ImageRgb8(
                    image::RgbImage::from_raw(16, 16, grey.iter().flat_map(|&v| [v, v, v]).collect()).unwrap(),
                ),
            ),
            (
                "rgb8.webp",
                image::DynamicImage::ImageRgb8(
                    image::RgbImage::from_raw(16, 16, grey.iter().flat_map(|&v| [v, v, v]).collect()).unwrap(),
                ),
            ),
        ];
        for (name, img) in images {
            let path = dir.path().join(name);
            img.save(&path).unwrap();
            let read = read_photo(&path).unwrap();
            for (p, &e) in read.pixels.iter().zip(&expected) {
                assert!(p.iter().all(|&c| (c - e).abs() < 1e-6), "{name}: {p:?} against {e}");
            }
        }
    }

    #[test]
    fn png_round_trip_keeps_linear_values_within_quantisation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.png");
        let mut img = LinearImage::filled(4, 3, [0.0; 3]);
        img.set(1, 2, [0.2, 0.5, 0.9]);
        write_png(&path, &img).unwrap();
        let back = read_photo(&path).unwrap();
        assert_eq!((back.width, back.height), (4, 3));
        for k in 0..3 {
            let (a, b) = (back.get(1, 2)[k], img.get(1, 2)[k]);
            assert!((a - b).abs() < 0.01, "{a} vs {b}");
        }
        // No temporary file is left next to the output.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_photos_colour_profile_is_read_and_written_into_the_png() {
        use image::ImageEncoder;
        // A profile's bytes as stored (longer than one JPEG segment holds, 65519 bytes).
        let profile: Vec<u8> = (0..70_000u32).map(|i| (i * 7 % 251) as u8).collect();
        let pixels: Vec<u8> = (0..8 * 6 * 3).map(|i| (i * 5 % 256) as u8).collect();
        let dir = tempfile::tempdir().unwrap();
        let png_path = dir.path().join("p3.png");
        let mut png = Vec::new();
        let mut encoder = image::codecs::png::PngEncoder::new(&mut png);
        encoder.set_icc_profile(profile.clone()).unwrap();
        encoder.write_image(&pixels, 8, 6, image::ExtendedColorType::Rgb8).unwrap();
        std::fs::write(&png_path, &png).unwrap();
        let jpeg_path = dir.path().join("p3.jpg");
        let mut jpeg = Vec::new();
        let mut encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95);
        encoder.set_icc_profile(profile.clone()).unwrap();
        encoder.write_image(&pixels, 8, 6, image::ExtendedColorType::Rgb8).unwrap();
        std::fs::write(&jpeg_path, &jpeg).unwrap();
        for path in [&png_path, &jpeg_path] {
            let photo = read_photo_file(path).unwrap();
            assert!(photo.colour_profile.as_ref() == Some(&profile), "{}: the profile was not read", path.display());
            assert_eq!(photo.image, read_photo(path).unwrap());
        }
        // Written with the profile, read back: the same profile, and every pixel as it was read.
        let photo = read_photo_file(&png_path).unwrap();
        let out = dir.path().join("aged.png");
        write_png_with(&out, &photo.image, photo.extras()).unwrap();
        let back = read_photo_file(&out).unwrap();
        assert!(back.colour_profile == photo.colour_profile, "the written PNG lost the profile");
        let stored: Vec<u8> =
            back.image.pixels.iter().flatten().map(|&v| (linear_to_srgb(v) * 255.0 + 0.5) as u8).collect();
        assert_eq!(stored, pixels, "an unchanged pixel must be written back as it was read");
        // Without a profile, none is written.
        write_png(&out, &photo.image).unwrap();
        assert_eq!(read_photo_file(&out).unwrap().colour_profile, None);
        assert_eq!(encode_png(&photo.image).unwrap(), std::fs::read(&out).unwrap());
    }

    #[test]
    fn a_description_is_written_into_a_valid_png_text_chunk() {
        let image = LinearImage::filled(5, 4, [0.2, 0.4, 0.6]);
        let text = "Synthetic image made by faceage — aged from 35 to 70 years";
        let plain = encode_png(&image).unwrap();
        let noted = encode_png_with(&image, PhotoExtras { description: Some(text), ..PhotoExtras::default() }).unwrap();
        assert_eq!(png_description(&noted).as_deref(), Some(text));
        assert_eq!(png_description(&plain), None);
        // Every chunk's CRC holds, and the pixels are those of the PNG without the note.
        let mut at = 8;
        while at < noted.len() {
            let length = u32::from_be_bytes(noted[at..at + 4].try_into().unwrap()) as usize;
            let stored = u32::from_be_bytes(noted[at + 8 + length..at + 12 + length].try_into().unwrap());
            assert_eq!(crc32fast::hash(&noted[at + 4..at + 8 + length]), stored, "chunk at {at}");
            at += 12 + length;
        }
        assert_eq!(at, noted.len());
        let decode = |png: &[u8]| image::load_from_memory(png).unwrap().to_rgb8().into_raw();
        assert_eq!(decode(&noted), decode(&plain));
    }

    #[test]
    fn a_16_bit_photo_is_written_back_in_16_bits() {
        let dir = tempfile::tempdir().unwrap();
        // Every 16-bit level of the sRGB curve's dark end and a spread of the others, and
        // a 16-bit alpha.
        let samples: Vec<u16> =
            (0..64 * 32 * 4).map(|i| if i < 4096 { i as u16 } else { (i * 7919 % 65536) as u16 }).collect();
        let path = dir.path().join("deep.png");
        image::ImageBuffer::<image::Rgba<u16>, _>::from_raw(64, 32, samples.clone()).unwrap().save(&path).unwrap();
        let photo = read_photo_file(&path).unwrap();
        assert!(photo.deep, "a 16-bit PNG was taken for 8-bit");
        let out = dir.path().join("aged.png");
        write_png_with(&out, &photo.image, photo.extras()).unwrap();
        let back = image::open(&out).unwrap();
        assert_eq!(back.color(), image::ColorType::Rgba16);
        let back = back.to_rgba16().into_raw();
        let worst = back.iter().zip(&samples).map(|(a, b)| (*a as i32 - *b as i32).abs()).max().unwrap();
        assert!(worst <= 1, "an unchanged 16-bit sample came back {worst} levels off");
        // An 8-bit photo stays 8-bit.
        let shallow = dir.path().join("shallow.png");
        write_png(&shallow, &photo.image).unwrap();
        assert!(!read_photo_file(&shallow).unwrap().deep);
        assert_eq!(image::open(&shallow).unwrap().color(), image::ColorType::Rgb8);
    }

    #[test]
    fn a_photos_alpha_channel_is_read_and_written_back() {
        use image::ImageEncoder;
        let dir = tempfile::tempdir().unwrap();
        let rgba: Vec<u8> =
            (0..8 * 6 * 4).map(|i| if i % 4 == 3 { (i * 11 % 256) as u8 } else { (i * 5 % 256) as u8 }).collect();
        let path = dir.path().join("cut_out.png");
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&rgba, 8, 6, image::ExtendedColorType::Rgba8)
            .unwrap();
        std::fs::write(&path, &png).unwrap();
        let photo = read_photo_file(&path).unwrap();
        let alpha = photo.alpha.as_ref().expect("the alpha channel was not read");
        let expected: Vec<f32> = rgba.chunks(4).map(|p| p[3] as f32 / 255.0).collect();
        assert_eq!(alpha, &expected);
        // Written back with it: the same RGBA bytes.
        let out = dir.path().join("aged.png");
        write_png_with(&out, &photo.image, photo.extras()).unwrap();
        let back = image::open(&out).unwrap();
        assert_eq!(back.color(), image::ColorType::Rgba8);
        assert_eq!(back.to_rgba8().into_raw(), rgba, "an unchanged pixel and its alpha must come back as read");
        // A 16-bit grey photo with alpha; an opaque one has none.
        let grey: Vec<u16> = (0..8 * 6 * 2).map(|i| if i % 2 == 1 { (i * 1000) as u16 } else { 30000 }).collect();
        let grey_path = dir.path().join("grey16.png");
        image::ImageBuffer::<image::LumaA<u16>, _>::from_raw(8, 6, grey.clone()).unwrap().save(&grey_path).unwrap();
        let grey_alpha = read_photo_file(&grey_path).unwrap().alpha.expect("16-bit alpha was not read");
        assert!((grey_alpha[3] - grey[7] as f32 / 65535.0).abs() < 1e-7);
        let opaque: Vec<u8> = rgba.chunks(4).flat_map(|p| [p[0], p[1], p[2], 255]).collect();
        let opaque_path = dir.path().join("opaque.png");
        image::RgbaImage::from_raw(8, 6, opaque).unwrap().save(&opaque_path).unwrap();
        assert_eq!(read_photo_file(&opaque_path).unwrap().alpha, None, "an opaque photo needs no alpha");
        // An alpha channel of the wrong length is refused.
        let short = PhotoExtras { alpha: Some(&[1.0; 5]), ..PhotoExtras::default() };
        assert!(encode_png_with(&photo.image, short).is_err());
    }

    #[test]
    fn exif_orientation_is_applied() {
        use image::ImageEncoder;
        // Stored 3 wide and 2 high with a red top-left pixel; EXIF orientation 6 says
        // "rotate 90° clockwise to view", so upright it is 2 × 3 with red at the top right.
        let mut stored = vec![0u8; 3 * 2 * 3];
        stored[0] = 255;
        let mut exif = b"II\x2a\0\x08\0\0\0\x01\0\x12\x01\x03\0\x01\0\0\0".to_vec();
        exif.extend_from_slice(&[6, 0, 0, 0, 0, 0, 0, 0]);
        let mut png = Vec::new();
        let mut encoder = image::codecs::png::PngEncoder::new(&mut png);
        encoder.set_exif_metadata(exif).unwrap();
        encoder.write_image(&stored, 3, 2, image::ExtendedColorType::Rgb8).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("portrait.png");
        std::fs::write(&path, png).unwrap();
        let upright = read_photo(&path).unwrap();
        assert_eq!((upright.width, upright.height), (2, 3));
        assert!(upright.get(1, 0)[0] > 0.99, "{:?}", upright.get(1, 0));
        assert!(upright.get(0, 0)[0] < 0.01, "{:?}", upright.get(0, 0));
    }

    #[test]
    fn a_cut_off_jpeg_is_an_error_naming_the_file() {
        let mut jpeg = Vec::new();
        let pixels: Vec<u8> = (0..64 * 48 * 3).map(|i| (i * 7 % 251) as u8).collect();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
            .encode(&pixels, 64, 48, image::ExtendedColorType::Rgb8)
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, bytes: &[u8]| {
            let path = dir.path().join(name);
            std::fs::write(&path, bytes).unwrap();
            path
        };
        assert!(read_photo(&write("whole.jpg", &jpeg)).is_ok());
        // A camera's trailer after the end marker is fine.
        let trailer = [jpeg.as_slice(), b"\xff\xda vendor data"].concat();
        assert!(read_photo(&write("trailer.jpg", &trailer)).is_ok());
        // Cut in the image data, and cut just before the end marker: the decoder alone
        // reads both without an error.
        for cut in [jpeg.len() / 2, jpeg.len() - 2] {
            let part = &jpeg[..cut];
            assert!(decode_upright(part).is_ok(), "the decoder now reports a cut at {cut} itself");
            let err = read_photo(&write("cut.jpg", part)).unwrap_err().to_string();
            assert!(err.contains("cut.jpg") && err.contains("cut off"), "{err}");
        }
        // Cut before the first scan.
        let err = read_photo(&write("header.jpg", &jpeg[..20])).unwrap_err().to_string();
        assert!(err.contains("cut off"), "{err}");
    }

    #[test]
    fn unreadable_photo_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.png");
        std::fs::write(&path, b"not an image").unwrap();
        let err = read_photo(&path).unwrap_err().to_string();
        assert!(err.contains("broken.png"), "{err}");
    }

    #[test]
    fn gif_has_one_frame_per_image_and_is_deterministic() {
        let a = LinearImage::filled(8, 6, [0.2; 3]);
        let b = LinearImage::filled(8, 6, [0.8; 3]);
        let gif = encode_gif(&[&a, &b, &a], 300, None).unwrap();
        assert_eq!(gif, encode_gif(&[&a, &b, &a], 300, None).unwrap());
        let decoder = image::codecs::gif::GifDecoder::new(std::io::Cursor::new(&gif)).unwrap();
        let frames = image::AnimationDecoder::into_frames(decoder).collect_frames().unwrap();
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[1].buffer().dimensions(), (8, 6));
    }

    #[test]
    fn a_gif_comment_is_written_and_read_back_and_leaves_the_frames() {
        let a = LinearImage::filled(8, 6, [0.2; 3]);
        let b = LinearImage::filled(8, 6, [0.8; 3]);
        // Longer than one 255-byte sub-block, and not only ASCII.
        let text = format!("Synthetic image made by faceage — {}", "aged ".repeat(80));
        let plain = encode_gif(&[&a, &b], 300, None).unwrap();
        let noted = encode_gif(&[&a, &b], 300, Some(&text)).unwrap();
        assert_eq!(gif_comment(&noted).as_deref(), Some(text.as_str()));
        assert_eq!(gif_comment(&plain), None, "a GIF without a comment was read as having one");
        assert_eq!(gif_comment(b"not a gif"), None);
        let frames = |gif: &[u8]| {
            let decoder = image::codecs::gif::GifDecoder::new(std::io::Cursor::new(gif)).unwrap();
            let frames = image::AnimationDecoder::into_frames(decoder).collect_frames().unwrap();
            frames.into_iter().map(|f| (f.delay(), f.into_buffer().into_raw())).collect::<Vec<_>>()
        };
        assert_eq!(frames(&noted), frames(&plain), "the comment changed the frames");
        // The comment stands before the first frame, where PIL reads it, after the loop count.
        let first_frame = |gif: &[u8]| gif.windows(2).position(|w| w == [GIF_EXTENSION, 0xF9]).unwrap();
        let comment_at = noted.windows(2).position(|w| w == [GIF_EXTENSION, GIF_COMMENT_LABEL]).unwrap();
        assert!(comment_at < first_frame(&noted) && noted[..comment_at].ends_with(&[0]), "comment at {comment_at}");
        assert!(noted[..comment_at].windows(8).any(|w| w == b"NETSCAPE"), "the loop count no longer comes first");
        // A GIF cut off inside its comment has none to read.
        assert_eq!(gif_comment(&noted[..comment_at + 100]), None);
    }

    #[test]
    fn contact_sheet_holds_every_cell_and_its_label() {
        let a = LinearImage::filled(10, 20, [0.5; 3]);
        let sheet = contact_sheet(&[(30.0, &a), (70.0, &a)], 40);
        assert_eq!(sheet.height, 40 + 28 + 16);
        assert_eq!(sheet.width, 8 + 2 * (20 + 8));
        // Label pixels are black somewhere under the first cell.
        let dark =
            (40 + 8..sheet.height).flat_map(|y| (0..28).map(move |x| (x, y))).any(|(x, y)| sheet.get(x, y)[0] == 0.0);
        assert!(dark);
    }

    /// A series keeps only its cells; the sheet made from them is the sheet of the
    /// full-size images.
    #[test]
    fn a_contact_sheet_of_cells_is_the_sheet_of_the_images() {
        let image = |w: u32, h: u32, seed: f32| LinearImage {
            width: w,
            height: h,
            pixels: (0..w * h).map(|i| [(i as f32 * 0.37 + seed).sin().abs(), 0.5, (i % 7) as f32 / 7.0]).collect(),
        };
        let (a, b) = (image(301, 397, 0.0), image(640, 480, 1.0));
        let full = contact_sheet(&[(30.0, &a), (70.0, &b)], 96);
        let (ca, cb) = (contact_sheet_cell(&a, 96), contact_sheet_cell(&b, 96));
        assert_eq!((ca.height, cb.width), (96, 128));
        assert_eq!(contact_sheet(&[(30.0, &ca), (70.0, &cb)], 96), full);
    }
}
