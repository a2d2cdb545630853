//! Pixel decoders shared by the frame sources: YUYV 4:2:2 → RGB8 (BT.601, integer
//! arithmetic), JPEG/MJPEG → RGB8 with `zune-jpeg` straight into the caller's frame buffer
//! (inserting the standard Huffman tables when a UVC MJPEG frame carries none), and PNG →
//! RGB8 into a reused buffer. Every decoder writes into a buffer the caller owns; the only
//! allocations per frame are the JPEG and PNG codecs' own internal tables.

use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::DecoderOptions;
use zune_jpeg::JpegDecoder;

/// YUYV (YUY2: Y0 U Y1 V for two pixels) to RGB8, BT.601 limited range ("studio swing",
/// what UVC cameras send): with C = Y − 16, D = U − 128, E = V − 128,
/// R = (298C + 409E + 128) >> 8, G = (298C − 100D − 208E + 128) >> 8,
/// B = (298C + 516D + 128) >> 8, each clamped to 0..=255 — the 8-bit fixed-point form of
/// R = 1.164C + 1.596E, G = 1.164C − 0.392D − 0.813E, B = 1.164C + 2.017D.
/// `src` holds `width_px × height_px × 2` bytes (`width_px` even), `dst` 3 bytes a pixel.
pub fn yuyv_to_rgb(
    src: &[u8],
    width_px: usize,
    height_px: usize,
    dst: &mut [u8],
) -> Result<(), String> {
    let pixels = width_px * height_px;
    if width_px % 2 != 0 {
        return Err(format!("YUYV needs an even width, got {width_px}"));
    }
    if src.len() < 2 * pixels {
        return Err(format!(
            "YUYV frame has {} bytes, {width_px}×{height_px} needs {}",
            src.len(),
            2 * pixels
        ));
    }
    if dst.len() != 3 * pixels {
        return Err(format!(
            "RGB buffer has {} bytes, {width_px}×{height_px} needs {}",
            dst.len(),
            3 * pixels
        ));
    }
    for (quad, out) in src[..2 * pixels]
        .chunks_exact(4)
        .zip(dst.chunks_exact_mut(6))
    {
        let d = quad[1] as i32 - 128;
        let e = quad[3] as i32 - 128;
        let r_off = 409 * e + 128;
        let g_off = -100 * d - 208 * e + 128;
        let b_off = 516 * d + 128;
        for (k, &y) in [quad[0], quad[2]].iter().enumerate() {
            let c = 298 * (y as i32 - 16);
            out[3 * k] = clamp_u8((c + r_off) >> 8);
            out[3 * k + 1] = clamp_u8((c + g_off) >> 8);
            out[3 * k + 2] = clamp_u8((c + b_off) >> 8);
        }
    }
    Ok(())
}

#[inline]
fn clamp_u8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// The standard Huffman tables of JPEG Annex K.3 (the ones MJPEG/UVC frames assume when they
/// omit their DHT segment, per the OpenDML spec) as one DHT segment: marker, length, then
/// DC luminance (class 0, id 0), AC luminance (1, 0), DC chrominance (0, 1), AC chrominance
/// (1, 1), each as 16 code-length counts followed by the symbols.
pub fn standard_dht_segment() -> &'static [u8] {
    &STANDARD_DHT
}

const DC_LUMA_BITS: [u8; 16] = [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0];
const DC_CHROMA_BITS: [u8; 16] = [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0];
const DC_VALUES: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
const AC_LUMA_BITS: [u8; 16] = [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7d];
const AC_LUMA_VALUES: [u8; 162] = [
    0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07,
    0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1, 0x15, 0x52, 0xd1, 0xf0,
    0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25, 0x26, 0x27, 0x28,
    0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49,
    0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69,
    0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
    0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7,
    0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5,
    0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2,
    0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8,
    0xf9, 0xfa,
];
const AC_CHROMA_BITS: [u8; 16] = [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77];
const AC_CHROMA_VALUES: [u8; 162] = [
    0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71,
    0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09, 0x23, 0x33, 0x52, 0xf0,
    0x15, 0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18, 0x19, 0x1a, 0x26,
    0x27, 0x28, 0x29, 0x2a, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48,
    0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68,
    0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87,
    0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5,
    0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3,
    0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda,
    0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8,
    0xf9, 0xfa,
];

/// Segment length: 2 length bytes + 4 × (class/id byte + 16 counts) + 12 + 162 + 12 + 162.
const DHT_LEN: usize = 2 + 4 * 17 + 12 + 162 + 12 + 162;
const STANDARD_DHT: [u8; 2 + DHT_LEN] = build_dht();

const fn build_dht() -> [u8; 2 + DHT_LEN] {
    let mut out = [0u8; 2 + DHT_LEN];
    out[0] = 0xFF;
    out[1] = 0xC4;
    out[2] = (DHT_LEN >> 8) as u8;
    out[3] = (DHT_LEN & 0xFF) as u8;
    let mut at = 4;
    at = put_table(&mut out, at, 0x00, &DC_LUMA_BITS, &DC_VALUES);
    at = put_table(&mut out, at, 0x10, &AC_LUMA_BITS, &AC_LUMA_VALUES);
    at = put_table(&mut out, at, 0x01, &DC_CHROMA_BITS, &DC_VALUES);
    let _ = put_table(&mut out, at, 0x11, &AC_CHROMA_BITS, &AC_CHROMA_VALUES);
    out
}

const fn put_table(
    out: &mut [u8; 2 + DHT_LEN],
    mut at: usize,
    class_id: u8,
    bits: &[u8; 16],
    values: &[u8],
) -> usize {
    out[at] = class_id;
    at += 1;
    let mut i = 0;
    while i < 16 {
        out[at] = bits[i];
        at += 1;
        i += 1;
    }
    let mut j = 0;
    while j < values.len() {
        out[at] = values[j];
        at += 1;
        j += 1;
    }
    at
}

/// Whether the JPEG stream defines Huffman tables (a DHT marker before the first SOS).
/// Walks the marker segments by their lengths; a malformed stream answers `true` so the
/// decoder reports the real error.
pub fn has_huffman_tables(jpeg: &[u8]) -> bool {
    let mut i = 2; // past SOI
    while i + 4 <= jpeg.len() {
        if jpeg[i] != 0xFF {
            return true;
        }
        let marker = jpeg[i + 1];
        match marker {
            0xC4 => return true,
            0xDA => return false,
            0xFF => {
                i += 1;
                continue;
            }
            0xD0..=0xD9 | 0x01 => {
                i += 2;
                continue;
            }
            _ => {}
        }
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        if len < 2 {
            return true;
        }
        i += 2 + len;
    }
    true
}

/// Whether a JPEG stream ends with its EOI marker (FF D9), after any zero padding (V4L2
/// drivers pad MJPEG buffers with zeros). A stream cut short ends inside the entropy-coded
/// data, where FF is always followed by 00 or a restart marker, never by D9.
pub fn ends_with_eoi(jpeg: &[u8]) -> bool {
    let end = jpeg.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    end >= 4 && jpeg[end - 2..end] == [0xFF, 0xD9]
}

/// A JPEG/MJPEG decoder writing RGB8 into the caller's buffer. Keeps one scratch buffer for
/// frames that need the standard Huffman tables inserted (allocated once, grown to the
/// largest such frame).
#[derive(Debug, Clone, Default)]
pub struct JpegToRgb {
    with_tables: Vec<u8>,
    /// Frames that lacked a DHT segment and had the standard tables inserted.
    pub tables_inserted: u64,
}

impl JpegToRgb {
    pub fn new() -> Self {
        Self::default()
    }

    /// The (width, height) a JPEG stream declares.
    pub fn dimensions(jpeg: &[u8]) -> Result<(usize, usize), String> {
        let mut d = JpegDecoder::new(ZCursor::new(jpeg));
        d.decode_headers().map_err(|e| format!("JPEG: {e:?}"))?;
        let (w, h) = d.dimensions().ok_or("JPEG: no frame header")?;
        Ok((w, h))
    }

    /// Decodes `jpeg` into `dst` (RGB8, `width_px × height_px × 3` bytes); a frame of another
    /// size is refused with both sizes.
    pub fn decode_into(
        &mut self,
        jpeg: &[u8],
        width_px: usize,
        height_px: usize,
        dst: &mut [u8],
    ) -> Result<(), String> {
        if jpeg.len() < 4 || jpeg[0] != 0xFF || jpeg[1] != 0xD8 {
            return Err("not a JPEG stream (no SOI marker)".into());
        }
        if !ends_with_eoi(jpeg) {
            // zune-jpeg fills the missing rows with grey and reports success.
            return Err(format!(
                "JPEG: truncated: the {} bytes do not end with the end-of-image marker FF D9",
                jpeg.len()
            ));
        }
        let data: &[u8] = if has_huffman_tables(jpeg) {
            jpeg
        } else {
            // Insert the standard tables right after SOI; the rest is unchanged.
            self.with_tables.clear();
            self.with_tables.extend_from_slice(&jpeg[..2]);
            self.with_tables.extend_from_slice(&STANDARD_DHT);
            self.with_tables.extend_from_slice(&jpeg[2..]);
            self.tables_inserted += 1;
            &self.with_tables
        };
        let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
        let mut d = JpegDecoder::new_with_options(ZCursor::new(data), options);
        d.decode_headers().map_err(|e| format!("JPEG: {e:?}"))?;
        let (w, h) = d.dimensions().ok_or("JPEG: no frame header")?;
        if (w, h) != (width_px, height_px) {
            return Err(format!(
                "JPEG frame is {w}×{h}, expected {width_px}×{height_px}"
            ));
        }
        if dst.len() != 3 * width_px * height_px {
            return Err(format!(
                "RGB buffer has {} bytes, {width_px}×{height_px} needs {}",
                dst.len(),
                3 * width_px * height_px
            ));
        }
        d.decode_into(dst).map_err(|e| format!("JPEG: {e:?}"))
    }
}

/// Decodes a PNG (grey, grey+alpha, RGB or RGBA, 8 bit) into `dst` as RGB8, through the
/// reused `scratch` buffer.
pub fn png_to_rgb(
    png_bytes: &[u8],
    width_px: usize,
    height_px: usize,
    scratch: &mut Vec<u8>,
    dst: &mut [u8],
) -> Result<(), String> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(|e| format!("PNG: {e}"))?;
    let size = reader.output_buffer_size().ok_or("PNG: image too large")?;
    scratch.resize(size, 0);
    let info = reader
        .next_frame(scratch)
        .map_err(|e| format!("PNG: {e}"))?;
    if (info.width as usize, info.height as usize) != (width_px, height_px) {
        return Err(format!(
            "PNG frame is {}×{}, expected {width_px}×{height_px}",
            info.width, info.height
        ));
    }
    if dst.len() != 3 * width_px * height_px {
        return Err(format!(
            "RGB buffer has {} bytes, {width_px}×{height_px} needs {}",
            dst.len(),
            3 * width_px * height_px
        ));
    }
    let px = &scratch[..info.buffer_size()];
    match info.color_type {
        png::ColorType::Rgb => dst.copy_from_slice(px),
        png::ColorType::Rgba => {
            for (o, i) in dst.chunks_exact_mut(3).zip(px.chunks_exact(4)) {
                o.copy_from_slice(&i[..3]);
            }
        }
        png::ColorType::Grayscale => {
            for (o, &g) in dst.chunks_exact_mut(3).zip(px.iter()) {
                o.fill(g);
            }
        }
        png::ColorType::GrayscaleAlpha => {
            for (o, i) in dst.chunks_exact_mut(3).zip(px.chunks_exact(2)) {
                o.fill(i[0]);
            }
        }
        png::ColorType::Indexed => return Err("PNG: palette not expanded".into()),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The float BT.601 limited-range conversion, for comparison.
    fn bt601(y: u8, u: u8, v: u8) -> [f64; 3] {
        let (c, d, e) = (y as f64 - 16.0, u as f64 - 128.0, v as f64 - 128.0);
        [
            1.164 * c + 1.596 * e,
            1.164 * c - 0.392 * d - 0.813 * e,
            1.164 * c + 2.017 * d,
        ]
        .map(|x| x.clamp(0.0, 255.0))
    }

    #[test]
    fn yuyv_known_colours_decode_to_their_rgb() {
        // BT.601 limited range: black Y=16, white Y=235, and the 100 % colour-bar values
        // (Y, U, V) of pure red, green and blue (ITU-R BT.601 / SMPTE bars).
        let cases: [([u8; 3], [u8; 3]); 5] = [
            ([16, 128, 128], [0, 0, 0]),
            ([235, 128, 128], [255, 255, 255]),
            ([81, 90, 240], [255, 0, 0]),
            ([145, 54, 34], [0, 255, 0]),
            ([41, 240, 110], [0, 0, 255]),
        ];
        for ([y, u, v], want) in cases {
            // Two pixels, the second one 1 grey level brighter.
            let src = [y, u, y, v];
            let mut dst = [0u8; 6];
            yuyv_to_rgb(&src, 2, 1, &mut dst).unwrap();
            for k in 0..3 {
                // The 8-bit bar values are rounded: within 3 levels of the ideal colour.
                assert!(
                    (dst[k] as i32 - want[k] as i32).abs() <= 3,
                    "YUV {y},{u},{v} → {:?}, want {want:?}",
                    &dst[..3]
                );
            }
            assert_eq!(dst[..3], dst[3..]);
        }
    }

    #[test]
    fn yuyv_matches_the_float_formula_within_one_level() {
        // Every 7th value of Y, U and V: integer result within 1 level of the float one.
        let mut worst = 0.0f64;
        for y in (0..=255u8).step_by(7) {
            for u in (0..=255u8).step_by(7) {
                for v in (0..=255u8).step_by(7) {
                    let mut dst = [0u8; 6];
                    yuyv_to_rgb(&[y, u, y, v], 2, 1, &mut dst).unwrap();
                    let f = bt601(y, u, v);
                    for k in 0..3 {
                        worst = worst.max((dst[k] as f64 - f[k]).abs());
                    }
                }
            }
        }
        assert!(worst <= 1.0 + 1e-9, "worst difference {worst}");
    }

    #[test]
    fn yuyv_refuses_short_frames_and_odd_widths() {
        let mut dst = vec![0u8; 3 * 4];
        assert!(yuyv_to_rgb(&[0; 7], 2, 2, &mut dst)
            .unwrap_err()
            .contains("needs 8"));
        assert!(yuyv_to_rgb(&[0; 6], 3, 1, &mut dst[..9])
            .unwrap_err()
            .contains("even"));
    }

    #[test]
    fn the_standard_tables_are_well_formed() {
        let dht = standard_dht_segment();
        assert_eq!(dht.len(), 4 + 4 * 17 + 2 * 12 + 2 * 162);
        for (bits, values) in [
            (&DC_LUMA_BITS, &DC_VALUES[..]),
            (&DC_CHROMA_BITS, &DC_VALUES[..]),
            (&AC_LUMA_BITS, &AC_LUMA_VALUES[..]),
            (&AC_CHROMA_BITS, &AC_CHROMA_VALUES[..]),
        ] {
            assert_eq!(
                bits.iter().map(|&b| b as usize).sum::<usize>(),
                values.len()
            );
        }
    }

    /// A 64×48 test picture with colour gradients, encoded by the `image` crate.
    fn encoded_test_jpeg() -> (Vec<u8>, Vec<u8>) {
        let (w, h) = (64usize, 48usize);
        let mut rgb = Vec::new();
        for r in 0..h {
            for c in 0..w {
                rgb.extend_from_slice(&[(4 * c) as u8, (5 * r) as u8, ((c + r) * 2) as u8]);
            }
        }
        let mut jpeg = Vec::new();
        crate::codec::encode_jpeg_rgb(&rgb, w, h, 90, &mut jpeg).unwrap();
        (jpeg, rgb)
    }

    /// Removes every DHT segment, as a UVC camera's MJPEG frames come.
    fn strip_dht(jpeg: &[u8]) -> Vec<u8> {
        let mut out = jpeg[..2].to_vec();
        let mut i = 2;
        loop {
            assert_eq!(jpeg[i], 0xFF);
            let marker = jpeg[i + 1];
            if marker == 0xDA {
                out.extend_from_slice(&jpeg[i..]);
                return out;
            }
            let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
            if marker != 0xC4 {
                out.extend_from_slice(&jpeg[i..i + 2 + len]);
            }
            i += 2 + len;
        }
    }

    #[test]
    fn mjpeg_without_huffman_tables_decodes_equal_to_the_full_jpeg() {
        let (jpeg, original) = encoded_test_jpeg();
        assert!(has_huffman_tables(&jpeg));
        let stripped = strip_dht(&jpeg);
        assert!(!has_huffman_tables(&stripped));
        assert!(stripped.len() < jpeg.len());
        let mut dec = JpegToRgb::new();
        let (mut a, mut b) = (vec![0u8; 64 * 48 * 3], vec![1u8; 64 * 48 * 3]);
        dec.decode_into(&jpeg, 64, 48, &mut a).unwrap();
        assert_eq!(dec.tables_inserted, 0);
        dec.decode_into(&stripped, 64, 48, &mut b).unwrap();
        assert_eq!(dec.tables_inserted, 1);
        assert!(a == b, "the inserted standard tables are the encoder's");
        // And the decode is the picture: q90 within a mean error of 3 levels.
        let mae = a
            .iter()
            .zip(&original)
            .map(|(&x, &y)| (x as f64 - y as f64).abs())
            .sum::<f64>()
            / a.len() as f64;
        assert!(mae < 3.0, "mean abs error {mae}");
        // Without the tables the plain decoder cannot read it: the insertion is needed.
        let mut plain = JpegDecoder::new(ZCursor::new(&stripped[..]));
        assert!(plain.decode().is_err());
    }

    #[test]
    fn a_jpeg_of_the_wrong_size_is_refused_with_both_sizes() {
        let (jpeg, _) = encoded_test_jpeg();
        let mut dst = vec![0u8; 640 * 480 * 3];
        let e = JpegToRgb::new()
            .decode_into(&jpeg, 640, 480, &mut dst)
            .unwrap_err();
        assert!(e.contains("64×48") && e.contains("640×480"), "{e}");
        assert!(JpegToRgb::new()
            .decode_into(b"GIF89a", 1, 1, &mut dst[..3])
            .unwrap_err()
            .contains("SOI"));
        assert_eq!(JpegToRgb::dimensions(&jpeg).unwrap(), (64, 48));
    }

    #[test]
    fn png_grey_and_rgb_decode_to_rgb() {
        let grey: Vec<u8> = (0..12u8).map(|i| i * 20).collect();
        let mut bytes = Vec::new();
        crate::codec::encode_png(
            &grey,
            4,
            3,
            crate::codec::PngPixels::Grey,
            crate::codec::PngEffort::Small,
            &mut bytes,
        )
        .unwrap();
        let (mut scratch, mut dst) = (Vec::new(), vec![0u8; 36]);
        png_to_rgb(&bytes, 4, 3, &mut scratch, &mut dst).unwrap();
        for (i, px) in dst.chunks_exact(3).enumerate() {
            assert_eq!(px, [grey[i]; 3]);
        }
        assert!(png_to_rgb(&bytes, 5, 3, &mut scratch, &mut dst)
            .unwrap_err()
            .contains("4×3"));
    }
}
