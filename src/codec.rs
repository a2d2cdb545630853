//! Image encoders and the RGB canvas the views draw on: JPEG bytes of an RGB8 buffer
//! (`jpeg-encoder`: the recorder's /camera/image, the teacher's views, the simulated
//! camera's compression), PNG bytes of a grey or RGB buffer (`png`: floor masks, overlays,
//! eigen-images), and [`RgbImage`], a width × height × 3 buffer with bounds-checked pixel
//! access. The decoders the frame sources share are in `camera::decode` (zune-jpeg, png).
//!
//! These two small crates replace the `image` crate: it and its colour-management
//! dependencies (moxcms, pxfm), which none of these formats need, were 139 s of CPU in the
//! first build (`cargo build --release --timings`: image 39 s, moxcms 70 s, pxfm 30 s).

use std::path::Path;

/// An encoder's refusal: the buffer does not hold width × height pixels, a side does not
/// fit the format, or the codec failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    #[error("{what}: the buffer holds {got} bytes, {width_px}×{height_px} needs {expected}")]
    BufferSize {
        what: &'static str,
        got: usize,
        expected: usize,
        width_px: usize,
        height_px: usize,
    },
    #[error("{what}: {width_px}×{height_px} is too large (at most 65535 a side)")]
    TooLarge {
        what: &'static str,
        width_px: usize,
        height_px: usize,
    },
    #[error("{0}")]
    Codec(String),
    #[error("{path}: {reason}")]
    File { path: String, reason: String },
}

fn check_len(
    what: &'static str,
    pixels: &[u8],
    channels: usize,
    width_px: usize,
    height_px: usize,
) -> Result<(), CodecError> {
    let expected = channels * width_px * height_px;
    if pixels.len() != expected {
        return Err(CodecError::BufferSize {
            what,
            got: pixels.len(),
            expected,
            width_px,
            height_px,
        });
    }
    Ok(())
}

/// Appends the baseline JPEG of an RGB8 buffer (row-major, 3 bytes a pixel) at `quality`
/// (1..=100, clamped; below 90 the chroma is subsampled 2 × 2) to `out`.
pub fn encode_jpeg_rgb(
    rgb: &[u8],
    width_px: usize,
    height_px: usize,
    quality: u8,
    out: &mut Vec<u8>,
) -> Result<(), CodecError> {
    check_len("JPEG", rgb, 3, width_px, height_px)?;
    let (Ok(w), Ok(h)) = (u16::try_from(width_px), u16::try_from(height_px)) else {
        return Err(CodecError::TooLarge {
            what: "JPEG",
            width_px,
            height_px,
        });
    };
    jpeg_encoder::Encoder::new(out, quality.clamp(1, 100))
        .encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| CodecError::Codec(format!("JPEG: {e}")))
}

/// The pixel layout of a PNG.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PngPixels {
    /// One byte a pixel.
    Grey,
    /// Three bytes a pixel.
    Rgb,
}

/// How hard the PNG encoder works: `Fast` for what is written every frame (the recorder's
/// floor masks: the Sub filter and fast deflate), `Small` for files written once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PngEffort {
    Fast,
    Small,
}

/// Appends the 8-bit PNG of `pixels` (row-major) to `out`.
pub fn encode_png(
    pixels: &[u8],
    width_px: usize,
    height_px: usize,
    layout: PngPixels,
    effort: PngEffort,
    out: &mut Vec<u8>,
) -> Result<(), CodecError> {
    let (channels, colour) = match layout {
        PngPixels::Grey => (1, png::ColorType::Grayscale),
        PngPixels::Rgb => (3, png::ColorType::Rgb),
    };
    check_len("PNG", pixels, channels, width_px, height_px)?;
    let (Ok(w), Ok(h)) = (u32::try_from(width_px), u32::try_from(height_px)) else {
        return Err(CodecError::TooLarge {
            what: "PNG",
            width_px,
            height_px,
        });
    };
    let mut encoder = png::Encoder::new(out, w, h);
    encoder.set_color(colour);
    encoder.set_depth(png::BitDepth::Eight);
    match effort {
        PngEffort::Fast => {
            encoder.set_compression(png::Compression::Fast);
            encoder.set_filter(png::Filter::Sub);
        }
        PngEffort::Small => encoder.set_compression(png::Compression::Balanced),
    }
    let codec = |e: png::EncodingError| CodecError::Codec(format!("PNG: {e}"));
    let mut writer = encoder.write_header().map_err(codec)?;
    writer.write_image_data(pixels).map_err(codec)?;
    writer.finish().map_err(codec)
}

/// Writes the PNG of `pixels` to `path`.
pub fn save_png(
    path: &Path,
    pixels: &[u8],
    width_px: usize,
    height_px: usize,
    layout: PngPixels,
) -> Result<(), CodecError> {
    let mut bytes = Vec::new();
    encode_png(
        pixels,
        width_px,
        height_px,
        layout,
        PngEffort::Small,
        &mut bytes,
    )?;
    std::fs::write(path, bytes).map_err(|e| CodecError::File {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// `pixels` (grey, `width_px × height_px`) enlarged `scale` times by repeating each pixel
/// (nearest neighbour), so that a 20 × 20 eigen-image can be seen.
pub fn enlarge_grey(pixels: &[u8], width_px: usize, height_px: usize, scale: usize) -> Vec<u8> {
    let scale = scale.max(1);
    let mut out = Vec::with_capacity(pixels.len() * scale * scale);
    for row in pixels.chunks_exact(width_px.max(1)).take(height_px) {
        let start = out.len();
        for &p in row {
            out.extend(std::iter::repeat_n(p, scale));
        }
        for _ in 1..scale {
            out.extend_from_within(start..start + width_px * scale);
        }
    }
    out
}

/// An RGB8 image: `rgb` holds `width_px × height_px × 3` bytes, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width_px: usize,
    pub height_px: usize,
    pub rgb: Vec<u8>,
}

impl RgbImage {
    /// A black image.
    pub fn new(width_px: usize, height_px: usize) -> Self {
        Self {
            width_px,
            height_px,
            rgb: vec![0; 3 * width_px * height_px],
        }
    }

    /// The image of `rgb`, refused when its length is not `width_px × height_px × 3`.
    pub fn from_raw(width_px: usize, height_px: usize, rgb: Vec<u8>) -> Result<Self, CodecError> {
        check_len("RGB image", &rgb, 3, width_px, height_px)?;
        Ok(Self {
            width_px,
            height_px,
            rgb,
        })
    }

    /// The colour at (`row`, `col`); `None` outside the image.
    pub fn get(&self, row: usize, col: usize) -> Option<[u8; 3]> {
        (row < self.height_px && col < self.width_px).then(|| {
            let o = 3 * (row * self.width_px + col);
            [self.rgb[o], self.rgb[o + 1], self.rgb[o + 2]]
        })
    }

    /// Sets (`row`, `col`) to `colour`; a point outside the image is left out.
    pub fn put(&mut self, row: usize, col: usize, colour: [u8; 3]) {
        if row < self.height_px && col < self.width_px {
            let o = 3 * (row * self.width_px + col);
            self.rgb[o..o + 3].copy_from_slice(&colour);
        }
    }

    /// Sets the pixel nearest to the fractional (`row`, `col`), if it is in the image.
    pub fn put_nearest(&mut self, row: f64, col: f64, colour: [u8; 3]) {
        let (r, c) = (row.round(), col.round());
        if r >= 0.0 && c >= 0.0 && r < self.height_px as f64 && c < self.width_px as f64 {
            self.put(r as usize, c as usize, colour);
        }
    }

    /// Appends the JPEG at `quality` to `out`.
    pub fn encode_jpeg(&self, quality: u8, out: &mut Vec<u8>) -> Result<(), CodecError> {
        encode_jpeg_rgb(&self.rgb, self.width_px, self.height_px, quality, out)
    }

    /// Writes the image to `path`: PNG for `.png`, JPEG (quality 90) for `.jpg`/`.jpeg`.
    pub fn save(&self, path: &Path) -> Result<(), CodecError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("png") => save_png(
                path,
                &self.rgb,
                self.width_px,
                self.height_px,
                PngPixels::Rgb,
            ),
            Some("jpg" | "jpeg") => {
                let mut bytes = Vec::new();
                self.encode_jpeg(90, &mut bytes)?;
                std::fs::write(path, bytes).map_err(|e| CodecError::File {
                    path: path.display().to_string(),
                    reason: e.to_string(),
                })
            }
            _ => Err(CodecError::File {
                path: path.display().to_string(),
                reason: "the image format is named by the extension: .png, .jpg or .jpeg".into(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::decode::{png_to_rgb, JpegToRgb};

    /// A smooth colour ramp (JPEG's 8 × 8 blocks hold it well).
    fn ramp(w: usize, h: usize) -> Vec<u8> {
        let mut rgb = Vec::with_capacity(3 * w * h);
        for r in 0..h {
            for c in 0..w {
                rgb.extend_from_slice(&[
                    (c * 255 / w) as u8,
                    (r * 255 / h) as u8,
                    ((r + c) * 127 / (w + h)) as u8,
                ]);
            }
        }
        rgb
    }

    #[test]
    fn jpeg_decodes_to_the_image_within_its_quantisation() {
        let (w, h) = (64, 48);
        let rgb = ramp(w, h);
        for q in [50u8, 85, 95] {
            let mut jpeg = Vec::new();
            encode_jpeg_rgb(&rgb, w, h, q, &mut jpeg).unwrap();
            assert_eq!(JpegToRgb::dimensions(&jpeg).unwrap(), (w, h));
            let mut back = vec![0; 3 * w * h];
            JpegToRgb::new()
                .decode_into(&jpeg, w, h, &mut back)
                .unwrap();
            let mean_abs: f64 = rgb
                .iter()
                .zip(&back)
                .map(|(&a, &b)| (a as f64 - b as f64).abs())
                .sum::<f64>()
                / rgb.len() as f64;
            // A smooth ramp: under 3 grey levels on average at quality 50, under 1.5 at 95.
            let bound = if q >= 90 { 1.5 } else { 3.0 };
            assert!(mean_abs < bound, "quality {q}: mean |error| {mean_abs}");
        }
    }

    #[test]
    fn png_round_trips_exactly() {
        let (w, h) = (7, 5);
        let rgb = ramp(w, h);
        let grey: Vec<u8> = (0..w * h).map(|i| (i * 7) as u8).collect();
        for effort in [PngEffort::Fast, PngEffort::Small] {
            let mut bytes = Vec::new();
            encode_png(&rgb, w, h, PngPixels::Rgb, effort, &mut bytes).unwrap();
            let (mut scratch, mut back) = (Vec::new(), vec![0; 3 * w * h]);
            png_to_rgb(&bytes, w, h, &mut scratch, &mut back).unwrap();
            assert_eq!(back, rgb);
            bytes.clear();
            encode_png(&grey, w, h, PngPixels::Grey, effort, &mut bytes).unwrap();
            png_to_rgb(&bytes, w, h, &mut scratch, &mut back).unwrap();
            let expanded: Vec<u8> = grey.iter().flat_map(|&g| [g, g, g]).collect();
            assert_eq!(back, expanded);
        }
    }

    #[test]
    fn wrong_sizes_are_refused_with_the_sizes() {
        let e = encode_jpeg_rgb(&[0; 10], 2, 2, 80, &mut Vec::new()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "JPEG: the buffer holds 10 bytes, 2×2 needs 12"
        );
        let big = 70_000;
        assert!(matches!(
            encode_jpeg_rgb(&vec![0; 3 * big], big, 1, 80, &mut Vec::new()),
            Err(CodecError::TooLarge { .. })
        ));
        assert!(RgbImage::from_raw(2, 2, vec![0; 11]).is_err());
        let e = RgbImage::new(2, 2)
            .save(Path::new("/tmp/x.bmp"))
            .unwrap_err();
        assert!(e.to_string().contains(".png, .jpg or .jpeg"), "{e}");
    }

    #[test]
    fn enlarging_repeats_each_pixel_in_a_square() {
        let big = enlarge_grey(&[1, 2, 3, 4, 5, 6], 3, 2, 2);
        assert_eq!(
            big,
            [1, 1, 2, 2, 3, 3, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 4, 4, 5, 5, 6, 6]
        );
        assert_eq!(enlarge_grey(&[7, 8], 2, 1, 1), [7, 8]);
    }

    #[test]
    fn pixels_outside_are_left_out() {
        let mut img = RgbImage::new(3, 2);
        img.put(1, 2, [1, 2, 3]);
        img.put(2, 0, [9, 9, 9]);
        img.put_nearest(-0.6, 0.0, [9, 9, 9]);
        img.put_nearest(0.4, 0.6, [4, 5, 6]);
        assert_eq!(img.get(1, 2), Some([1, 2, 3]));
        assert_eq!(img.get(0, 1), Some([4, 5, 6]));
        assert_eq!(img.get(2, 0), None);
        let painted = img.rgb.iter().filter(|&&b| b != 0).count();
        assert_eq!(painted, 6, "two pixels written");
    }
}
