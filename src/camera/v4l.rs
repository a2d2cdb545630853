//! V4L2 capture (cargo feature `v4l`, on by default; the `v4l` crate's bindings need
//! `libclang-dev` at build time): opens a camera device, negotiates size, pixel format
//! (YUYV or MJPEG) and frame rate, and streams through four memory-mapped buffers. Each grab
//! waits for the next buffer (at most 2 s) and decodes it straight into the caller's frame:
//! YUYV with the integer BT.601 conversion, MJPEG with `zune-jpeg`, inserting the standard
//! Huffman tables when a UVC frame has none ([`super::decode`]). The frame is stamped with the
//! run's clock at the grab call (the grabber's `now_s`), so its age is over- rather than
//! under-estimated, by at most one frame period.
//!
//! A requested format the device does not offer is refused with the formats it does offer;
//! a size the driver changes (drivers pick the nearest they support) is refused with both
//! sizes, as the calibration is for one size only.
//!
//! Not run on the development machine: it has no camera, so this loop is built and its
//! decoders unit-tested, but capture itself has not been exercised against a device.

use std::io;
use std::path::Path;

use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, Format, FourCC};

use super::decode::{yuyv_to_rgb, JpegToRgb};
use super::spec::PixelFormat;
use super::{check_size, CameraError, Frame, FrameSource, Grab};

/// What to ask the device for.
#[derive(Debug, Clone, PartialEq)]
pub struct V4lOptions {
    pub width_px: usize,
    pub height_px: usize,
    pub format: PixelFormat,
    pub fps: f64,
}

/// An open, streaming V4L2 camera.
pub struct V4lCamera {
    device_name: String,
    // The stream holds the device's handle; `_device` keeps the device open as long.
    stream: Stream<'static>,
    _device: Device,
    options: V4lOptions,
    jpeg: JpegToRgb,
}

fn device_error(device: &str, reason: impl std::fmt::Display) -> CameraError {
    CameraError::Device {
        device: format!("v4l:{device}"),
        reason: reason.to_string(),
    }
}

impl V4lCamera {
    /// Opens `device` and sets the format and rate; see the module docs for the refusals.
    pub fn open(device: &Path, options: V4lOptions) -> Result<Self, CameraError> {
        let name = device.display().to_string();
        let dev = Device::with_path(device).map_err(|e| device_error(&name, e))?;
        let offered = dev
            .enum_formats()
            .map_err(|e| device_error(&name, format!("cannot list formats: {e}")))?;
        let want = FourCC::new(&options.format.fourcc());
        if !offered.iter().any(|d| d.fourcc == want) {
            let list: Vec<String> = offered
                .iter()
                .map(|d| format!("{} ({})", d.fourcc, d.description))
                .collect();
            return Err(device_error(
                &name,
                format!(
                    "does not offer {} ({}); it offers: {} (omnipilot decodes {})",
                    options.format.name(),
                    want,
                    if list.is_empty() {
                        "nothing".to_string()
                    } else {
                        list.join(", ")
                    },
                    PixelFormat::ALLOWED
                ),
            ));
        }
        let fmt = dev
            .set_format(&Format::new(
                options.width_px as u32,
                options.height_px as u32,
                want,
            ))
            .map_err(|e| device_error(&name, format!("cannot set the format: {e}")))?;
        if (fmt.width as usize, fmt.height as usize) != (options.width_px, options.height_px)
            || fmt.fourcc != want
        {
            return Err(device_error(
                &name,
                format!(
                    "asked for {}×{} {}, the driver set {}×{} {}; the calibration needs the asked size",
                    options.width_px, options.height_px, want, fmt.width, fmt.height, fmt.fourcc
                ),
            ));
        }
        let fps = options.fps.round().max(1.0) as u32;
        if let Err(e) = dev.set_params(&v4l::video::capture::Parameters::with_fps(fps)) {
            // Some drivers have a fixed rate: capture still works at theirs.
            tracing::warn!("v4l:{name}: cannot set {fps} fps: {e}");
        }
        let mut stream = Stream::with_buffers(&dev, Type::VideoCapture, 4)
            .map_err(|e| device_error(&name, format!("cannot map capture buffers: {e}")))?;
        stream.set_timeout(std::time::Duration::from_secs(2));
        Ok(Self {
            device_name: name,
            stream,
            _device: dev,
            options,
            jpeg: JpegToRgb::new(),
        })
    }

    /// MJPEG frames that lacked Huffman tables (the standard ones were inserted).
    pub fn tables_inserted(&self) -> u64 {
        self.jpeg.tables_inserted
    }
}

impl FrameSource for V4lCamera {
    fn describe(&self) -> String {
        format!(
            "v4l:{} {}x{} {} {}fps",
            self.device_name,
            self.options.width_px,
            self.options.height_px,
            self.options.format.name(),
            self.options.fps
        )
    }

    fn size_px(&self) -> (usize, usize) {
        (self.options.width_px, self.options.height_px)
    }

    fn grab(&mut self, frame: &mut Frame, now_s: f64) -> Result<Grab, CameraError> {
        let (w, h) = self.size_px();
        check_size(frame, w, h)?;
        let (buf, meta) = CaptureStream::next(&mut self.stream).map_err(|e: io::Error| {
            device_error(&self.device_name, format!("capture failed: {e}"))
        })?;
        let used = (meta.bytesused as usize).min(buf.len());
        let data = &buf[..used];
        let result = match self.options.format {
            PixelFormat::Yuyv => yuyv_to_rgb(data, w, h, &mut frame.rgb),
            PixelFormat::Mjpeg => self.jpeg.decode_into(data, w, h, &mut frame.rgb),
        };
        result.map_err(|reason| CameraError::Decode {
            seq: meta.sequence as u64,
            reason,
        })?;
        frame.stamp_s = now_s;
        Ok(Grab::Frame)
    }
}
