//! Sensing with the camera: the [`Frame`] every stage reads, the [`FrameSource`] trait every
//! camera implements (V4L2 capture, replay of a recording, the simulated camera), and the
//! [`grabber`] thread that keeps only the newest frame for the control loop.
//!
//! A source fills a frame the caller owns, so steady-state capture reuses the same few
//! buffers and allocates nothing (beyond a JPEG/PNG codec's internal tables). Sources:
//! [`SimCamera`](crate::sim::camera::SimCamera), the simulated omnidirectional camera
//! (renders a world at a pose, optional noise and JPEG, paced or lockstep);
//! [`replay::ReplayCamera`], the frames of an MCAP recording; `v4l::V4lCamera`, a V4L2 camera
//! (YUYV or MJPEG; cargo feature `v4l`, on by default). [`spec::CameraSpec`] is the text a
//! user names one by; [`decode`] holds the pixel decoders they share.

pub mod decode;
pub mod grabber;
pub mod replay;
pub mod spec;
#[cfg(feature = "v4l")]
pub mod v4l;

use thiserror::Error;

/// One RGB8 image, row-major, 3 bytes per pixel, with the capture time on the run's clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width_px: usize,
    pub height_px: usize,
    /// `height_px × width_px × 3` bytes, R G B.
    pub rgb: Vec<u8>,
    /// Capture time (s, the run's clock).
    pub stamp_s: f64,
    /// When the grabber handed the frame over (s, the run's clock; −∞ before): the start of
    /// the frame-to-command latency. After `stamp_s` by the source's own delay (a camera's
    /// transfer and decoding, the simulator's rendering).
    pub grabbed_s: f64,
    /// Sequence number assigned by the grabber (1 = first frame; 0 = never filled).
    pub seq: u64,
}

impl Frame {
    /// A black frame of the given size, never filled.
    pub fn new(width_px: usize, height_px: usize) -> Self {
        Self {
            width_px,
            height_px,
            rgb: vec![0; width_px * height_px * 3],
            stamp_s: f64::NEG_INFINITY,
            grabbed_s: f64::NEG_INFINITY,
            seq: 0,
        }
    }

    /// The pixel at (`row`, `col`), or `None` outside the image.
    pub fn pixel(&self, row: usize, col: usize) -> Option<[u8; 3]> {
        if row >= self.height_px || col >= self.width_px {
            return None;
        }
        let i = (row * self.width_px + col) * 3;
        Some([self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]])
    }
}

/// What a grab produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grab {
    /// The frame was filled.
    Frame,
    /// The source has no more frames (end of a recording).
    Ended,
}

#[derive(Debug, Error)]
pub enum CameraError {
    #[error("camera device {device}: {reason}")]
    Device { device: String, reason: String },
    #[error("frame {seq}: cannot decode: {reason}")]
    Decode { seq: u64, reason: String },
    #[error("frame buffer is {got_w}×{got_h} but the source delivers {want_w}×{want_h}")]
    WrongSize {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
}

/// Anything that delivers frames. `grab` blocks until the next frame is available (a camera
/// waits for the sensor, a replay or a simulated camera paces itself or not at all) and
/// writes it into `frame`, which has the size [`FrameSource::size_px`] reports.
pub trait FrameSource: Send {
    /// What the source is, for logs and reports (`v4l:/dev/video0`, `replay:run.mcap`, …).
    fn describe(&self) -> String;
    /// Image size (width, height) in pixels.
    fn size_px(&self) -> (usize, usize);
    /// Fills `frame.rgb` and `frame.stamp_s`; `now_s` is the run's clock at the call.
    fn grab(&mut self, frame: &mut Frame, now_s: f64) -> Result<Grab, CameraError>;
}

/// Checks that `frame` matches the source's size; sources call this first in `grab`.
pub fn check_size(frame: &Frame, width_px: usize, height_px: usize) -> Result<(), CameraError> {
    if frame.width_px != width_px
        || frame.height_px != height_px
        || frame.rgb.len() != width_px * height_px * 3
    {
        return Err(CameraError::WrongSize {
            got_w: frame.width_px,
            got_h: frame.height_px,
            want_w: width_px,
            want_h: height_px,
        });
    }
    Ok(())
}
