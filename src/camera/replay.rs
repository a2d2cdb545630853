//! Replay of recorded frames: a [`FrameSource`] reading the `foxglove.CompressedImage`
//! frames (JPEG or PNG) of an MCAP file — ours (`/camera/image` in `run.mcap`, protobuf;
//! recordings made before it, such as the committed `benches/data/frames.mcap`, JSON) or any
//! other recording with that schema in JSON (base64 `data`) or protobuf encoding.
//!
//! [`ImageRecording::open`] reads the file once, picks the image topic (`/camera/image`, or
//! the only image topic, or the one asked for), and keeps each frame's compressed bytes and
//! time (through `mcap_read`, which checks chunk CRCs); a file that is not MCAP, has no
//! image channel or no readable frame, or frames of another size than expected is refused
//! there with the reason. A corrupt chunk, an undecodable frame or one of another size than
//! the first is skipped, and a file cut short by a kill is read up to its last complete
//! chunk (the recorder flushes every second); both are reported in
//! [`ImageRecording::damage`].
//!
//! [`ReplayCamera`] then decodes one frame per grab into the caller's reused frame buffer
//! (JPEG by `zune-jpeg` straight into it; PNG through one reused scratch buffer), either
//! [`ReplayPacing::Fast`] (at once, stamped with the recorded time) or
//! [`ReplayPacing::Recorded`] (frame k released at t0 + (t_k − t_0) on the given clock and
//! stamped with that clock, as a live camera would be). Recorded times are seconds from the
//! recording's run start: the `epoch_ns` of our `run` metadata, else the first frame.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use base64::Engine;
use thiserror::Error;

use super::decode::{png_to_rgb, JpegToRgb};
use super::{check_size, CameraError, Frame, FrameSource, Grab};
use crate::clock::Clock;
use crate::mcap_read::{self, Damage, McapReadError};

/// The topic our recorder writes frames to, preferred when a file has several image topics.
pub const DEFAULT_TOPIC: &str = "/camera/image";
/// The Foxglove schema name of compressed images.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error(transparent)]
    File(#[from] crate::files::FileError),
    #[error("recording {path}: not a readable MCAP file: {reason}")]
    NotMcap { path: String, reason: String },
    #[error("recording {path}: no image channel (schema foxglove.CompressedImage{wanted}); its topics: {topics}")]
    NoImages {
        path: String,
        wanted: String,
        topics: String,
    },
    #[error(
        "recording {path}: several image topics ({topics}) and none is /camera/image: name one"
    )]
    Ambiguous { path: String, topics: String },
    #[error("recording {path}: no readable frame on {topic}: {damage}")]
    Unreadable {
        path: String,
        topic: String,
        damage: String,
    },
    #[error("recording {path}: frames are {got_w}×{got_h}, expected {want_w}×{want_h} (the calibration's size)")]
    WrongSize {
        path: String,
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
}

/// Compression of a recorded frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    Jpeg,
    Png,
}

/// One recorded frame: its compressed bytes and times.
#[derive(Debug, Clone)]
pub struct RecordedImage {
    /// MCAP log time (ns since the Unix epoch, or whatever clock the writer used).
    pub log_time_ns: u64,
    /// Seconds from the recording's origin (see the module docs).
    pub time_s: f64,
    pub format: ImageFormat,
    pub bytes: Vec<u8>,
}

/// The image frames of one recording, in log-time order.
#[derive(Debug, Clone)]
pub struct ImageRecording {
    pub path: PathBuf,
    pub topic: String,
    pub width_px: usize,
    pub height_px: usize,
    pub frames: Vec<RecordedImage>,
    /// What was skipped (corrupt chunks, undecodable frames) and where a file cut short by
    /// a kill ends.
    pub damage: Damage,
}

#[derive(serde::Deserialize)]
struct JsonImage<'a> {
    #[serde(borrow)]
    data: Cow<'a, str>,
    #[serde(borrow)]
    format: Cow<'a, str>,
}

impl ImageRecording {
    /// Reads the image frames of `path` (topic `topic`, or the default choice); with
    /// `expect_size_px` a recording of another frame size is refused.
    pub fn open(
        path: &Path,
        topic: Option<&str>,
        expect_size_px: Option<(usize, usize)>,
    ) -> Result<Self, ReplayError> {
        let p = path.display().to_string();
        let bytes = mcap_read::read_file(path).map_err(|e| match e {
            McapReadError::File(source) => ReplayError::File(source),
            McapReadError::NotMcap { reason, .. } => ReplayError::NotMcap {
                path: p.clone(),
                reason,
            },
        })?;
        // (topic, is an image topic, encoding) in order of first message.
        let mut topics: Vec<(String, bool, String)> = Vec::new();
        // (index in `topics`, log time, message bytes borrowed from the file).
        let mut raw: Vec<(usize, u64, &[u8])> = Vec::new();
        let mut summary = mcap_read::for_each_message(&bytes, path, |m| {
            let is_image = m.schema_name == Some(COMPRESSED_IMAGE);
            let k = match topics.iter().position(|(t, ..)| t == m.topic) {
                Some(k) => k,
                None => {
                    topics.push((m.topic.to_string(), is_image, m.encoding.to_string()));
                    topics.len() - 1
                }
            };
            if is_image && topic.is_none_or(|t| t == m.topic) {
                raw.push((k, m.log_time_ns, m.data));
            }
            Ok(())
        })
        .map_err(|e| ReplayError::NotMcap {
            path: p.clone(),
            reason: e.to_string(),
        })?;
        let image_topics: Vec<&str> = topics
            .iter()
            .filter(|(_, img, _)| *img)
            .map(|(t, ..)| t.as_str())
            .collect();
        let chosen = match topic {
            Some(t) if image_topics.contains(&t) => t.to_string(),
            Some(_) | None if image_topics.is_empty() => {
                return Err(ReplayError::NoImages {
                    path: p,
                    wanted: topic.map(|t| format!(" on {t}")).unwrap_or_default(),
                    topics: list_or_none(topics.iter().map(|(t, ..)| t.as_str())),
                })
            }
            Some(t) => {
                return Err(ReplayError::NoImages {
                    path: p,
                    wanted: format!(" on {t}"),
                    topics: list_or_none(topics.iter().map(|(t, ..)| t.as_str())),
                })
            }
            None if image_topics.contains(&DEFAULT_TOPIC) => DEFAULT_TOPIC.to_string(),
            None if image_topics.len() == 1 => image_topics[0].to_string(),
            None => {
                return Err(ReplayError::Ambiguous {
                    path: p,
                    topics: image_topics.join(", "),
                })
            }
        };
        raw.retain(|(k, ..)| topics[*k].0 == chosen);
        raw.sort_by_key(|(_, t, _)| *t);
        let mut frames = Vec::with_capacity(raw.len());
        let mut size_px: Option<(usize, usize)> = None;
        for (index, (k, log_time_ns, data)) in raw.into_iter().enumerate() {
            let frame = compressed_image(&topics[k].2, data).and_then(|(format, bytes)| {
                let frame = RecordedImage {
                    log_time_ns,
                    time_s: 0.0,
                    format,
                    bytes,
                };
                let size = image_size(&frame)?;
                match size_px {
                    Some(first) if first != size => Err(format!(
                        "a {}×{} frame among {}×{} ones",
                        size.0, size.1, first.0, first.1
                    )),
                    _ => {
                        size_px = Some(size);
                        Ok(frame)
                    }
                }
            });
            match frame {
                Ok(f) => frames.push(f),
                Err(reason) => summary
                    .damage
                    .skip_message(format!("image message {index} on {chosen}: {reason}")),
            }
        }
        let Some((width_px, height_px)) = size_px else {
            return Err(ReplayError::Unreadable {
                path: p,
                topic: chosen,
                damage: summary.damage.to_string(),
            });
        };
        if let Some((want_w, want_h)) = expect_size_px {
            if (want_w, want_h) != (width_px, height_px) {
                return Err(ReplayError::WrongSize {
                    path: p,
                    got_w: width_px,
                    got_h: height_px,
                    want_w,
                    want_h,
                });
            }
        }
        let origin_ns = summary
            .metadata_value("run", "epoch_ns")
            .and_then(|v| v.parse().ok())
            .unwrap_or(frames[0].log_time_ns);
        for f in &mut frames {
            f.time_s = (f.log_time_ns as i128 - origin_ns as i128) as f64 * 1e-9;
        }
        Ok(Self {
            path: path.to_path_buf(),
            topic: chosen,
            width_px,
            height_px,
            frames,
            damage: summary.damage,
        })
    }
}

fn list_or_none<'a>(topics: impl Iterator<Item = &'a str>) -> String {
    let v: Vec<&str> = topics.collect();
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}

/// The format and raw compressed bytes of one `foxglove.CompressedImage` message.
fn compressed_image(encoding: &str, data: &[u8]) -> Result<(ImageFormat, Vec<u8>), String> {
    let (format, bytes) = match encoding {
        "json" => {
            let m: JsonImage =
                serde_json::from_slice(data).map_err(|e| format!("not a CompressedImage: {e}"))?;
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(m.data.as_bytes())
                .map_err(|e| format!("data is not base64: {e}"))?;
            (m.format.into_owned(), bytes)
        }
        "protobuf" => protobuf_image(data)?,
        other => {
            return Err(format!(
                "message encoding {other:?} is not supported: json or protobuf"
            ))
        }
    };
    let format = match format.to_ascii_lowercase().as_str() {
        "jpeg" | "jpg" => ImageFormat::Jpeg,
        "png" => ImageFormat::Png,
        f => return Err(format!("image format {f:?} is not supported: jpeg or png")),
    };
    Ok((format, bytes))
}

/// Fields 2 (`data`, bytes) and 3 (`format`, string) of a protobuf `foxglove.CompressedImage`;
/// other fields are skipped by their wire type.
fn protobuf_image(mut b: &[u8]) -> Result<(String, Vec<u8>), String> {
    fn varint(b: &mut &[u8]) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let (&byte, rest) = b.split_first().ok_or("protobuf: truncated varint")?;
            *b = rest;
            v |= ((byte & 0x7F) as u64) << shift;
            if byte & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("protobuf: varint too long".into())
    }
    let (mut data, mut format) = (None, None);
    while !b.is_empty() {
        let key = varint(&mut b)?;
        let (field, wire) = (key >> 3, key & 7);
        match wire {
            0 => {
                varint(&mut b)?;
            }
            1 | 5 => {
                let n = if wire == 1 { 8 } else { 4 };
                b = b.get(n..).ok_or("protobuf: truncated fixed field")?;
            }
            2 => {
                let n = varint(&mut b)? as usize;
                let v = b
                    .get(..n)
                    .ok_or("protobuf: truncated length-delimited field")?;
                b = &b[n..];
                match field {
                    2 => data = Some(v.to_vec()),
                    3 => format = Some(String::from_utf8_lossy(v).into_owned()),
                    _ => {}
                }
            }
            w => return Err(format!("protobuf: unsupported wire type {w}")),
        }
    }
    Ok((
        format.ok_or("protobuf CompressedImage without format")?,
        data.ok_or("protobuf CompressedImage without data")?,
    ))
}

fn image_size(frame: &RecordedImage) -> Result<(usize, usize), String> {
    match frame.format {
        ImageFormat::Jpeg => JpegToRgb::dimensions(&frame.bytes),
        ImageFormat::Png => {
            let d = png::Decoder::new(std::io::Cursor::new(&frame.bytes[..]));
            let r = d.read_info().map_err(|e| format!("PNG: {e}"))?;
            let i = r.info();
            Ok((i.width as usize, i.height as usize))
        }
    }
}

/// When `grab` returns.
#[derive(Clone)]
pub enum ReplayPacing {
    /// At once; the frame is stamped with its recorded time.
    Fast,
    /// Frame k at t0 + (t_k − t_0) on `clock` (t0 the first grab), stamped with the clock.
    Recorded { clock: Arc<dyn Clock> },
}

/// Decodes a recording's frames one per grab; see the module docs.
pub struct ReplayCamera {
    recording: ImageRecording,
    pacing: ReplayPacing,
    next: usize,
    t0_clock_s: Option<f64>,
    jpeg: JpegToRgb,
    png_scratch: Vec<u8>,
}

impl ReplayCamera {
    pub fn new(recording: ImageRecording, pacing: ReplayPacing) -> Self {
        let png_scratch = Vec::with_capacity(4 * recording.width_px * recording.height_px);
        Self {
            recording,
            pacing,
            next: 0,
            t0_clock_s: None,
            jpeg: JpegToRgb::new(),
            png_scratch,
        }
    }

    pub fn recording(&self) -> &ImageRecording {
        &self.recording
    }

    /// Frames delivered so far.
    pub fn delivered(&self) -> usize {
        self.next
    }

    /// Decodes recorded frame `k` into `frame.rgb` (no pacing, no stamp).
    pub fn decode(&mut self, k: usize, frame: &mut Frame) -> Result<(), CameraError> {
        let (w, h) = (self.recording.width_px, self.recording.height_px);
        check_size(frame, w, h)?;
        let f = &self.recording.frames[k];
        match f.format {
            ImageFormat::Jpeg => self.jpeg.decode_into(&f.bytes, w, h, &mut frame.rgb),
            ImageFormat::Png => png_to_rgb(&f.bytes, w, h, &mut self.png_scratch, &mut frame.rgb),
        }
        .map_err(|reason| CameraError::Decode {
            seq: k as u64 + 1,
            reason,
        })
    }
}

impl FrameSource for ReplayCamera {
    fn describe(&self) -> String {
        format!("replay:{}", self.recording.path.display())
    }

    fn size_px(&self) -> (usize, usize) {
        (self.recording.width_px, self.recording.height_px)
    }

    fn grab(&mut self, frame: &mut Frame, _now_s: f64) -> Result<Grab, CameraError> {
        let k = self.next;
        if k >= self.recording.frames.len() {
            return Ok(Grab::Ended);
        }
        let t_k = self.recording.frames[k].time_s;
        let stamp_s = match &self.pacing {
            ReplayPacing::Fast => t_k,
            ReplayPacing::Recorded { clock } => {
                let t0 = *self.t0_clock_s.get_or_insert_with(|| clock.now_s());
                let due = t0 + (t_k - self.recording.frames[0].time_s);
                let mut now = clock.now_s();
                while now < due {
                    std::thread::sleep(Duration::from_secs_f64((due - now).min(0.05)));
                    now = clock.now_s();
                }
                now
            }
        };
        self.next += 1;
        self.decode(k, frame)?;
        frame.stamp_s = stamp_s;
        Ok(Grab::Frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn protobuf_compressed_images_are_read_by_field_number() {
        // timestamp (1, a nested message), data (2), format (3), frame_id (4).
        let mut m = vec![0x0A, 0x04, 0x08, 0x01, 0x10, 0x02];
        m.extend_from_slice(&[0x12, 0x03, 0xFF, 0xD8, 0xFF]);
        m.extend_from_slice(&[0x1A, 0x04]);
        m.extend_from_slice(b"jpeg");
        m.extend_from_slice(&[0x22, 0x03]);
        m.extend_from_slice(b"cam");
        let (format, data) = compressed_image("protobuf", &m).unwrap();
        assert_eq!(
            (format, &data[..]),
            (ImageFormat::Jpeg, &[0xFF, 0xD8, 0xFF][..])
        );
        assert!(compressed_image("protobuf", &m[..8]).is_err());
        let e = compressed_image("cdr", &m).unwrap_err();
        assert!(e.contains("json or protobuf"), "{e}");
    }

    #[test]
    fn json_images_need_base64_data_and_a_known_format() {
        let ok =
            br#"{"timestamp":{"sec":0,"nsec":0},"frame_id":"c","data":"/9j/","format":"jpeg"}"#;
        let (f, d) = compressed_image("json", ok).unwrap();
        assert_eq!((f, &d[..]), (ImageFormat::Jpeg, &[0xFF, 0xD8, 0xFF][..]));
        let e = compressed_image("json", br#"{"data":"@@","format":"jpeg"}"#).unwrap_err();
        assert!(e.contains("base64"), "{e}");
        let e = compressed_image("json", br#"{"data":"","format":"webp"}"#).unwrap_err();
        assert!(e.contains("webp") && e.contains("jpeg or png"), "{e}");
    }
}
