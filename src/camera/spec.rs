//! Which camera a run uses, as text (`--camera` on the command line, `camera.source` in the
//! config) and as the typed [`CameraSpec`] it resolves to:
//!
//! | text | source |
//! |---|---|
//! | `none` | no camera: the percept never has features |
//! | `sim` | the simulated camera rendering the in-process simulator's world at its true pose |
//! | `sim:WORLD` | the simulated camera rendering WORLD (TOML or ARIA `.map`) at the world's start pose composed with the robot's odometry (MobileSim/AMRISim over `tcp:`) |
//! | `v4l:DEVICE[,WxH][,yuyv\|mjpeg][,FPSfps]` | a V4L2 camera, e.g. `v4l:/dev/video0,640x480,mjpeg,30fps` |
//! | `replay:FILE.mcap` | the `/camera/image` frames of a recording, paced by their timestamps |
//!
//! A text that is none of these is refused with the list of allowed forms; a bad V4L2 option
//! names the allowed values.

use std::fmt;
use std::path::{Path, PathBuf};

/// The pixel formats a V4L2 camera can deliver that we decode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// YUYV 4:2:2 (YUY2), converted with BT.601.
    Yuyv,
    /// Motion JPEG (one JPEG per frame, Huffman tables optional).
    Mjpeg,
}

impl PixelFormat {
    pub const ALLOWED: &'static str = "yuyv, mjpeg";

    pub fn parse(text: &str) -> Result<Self, String> {
        match text.to_ascii_lowercase().as_str() {
            "yuyv" | "yuy2" => Ok(PixelFormat::Yuyv),
            "mjpeg" | "mjpg" => Ok(PixelFormat::Mjpeg),
            other => Err(format!(
                "pixel format {other:?} is not supported: one of {}",
                Self::ALLOWED
            )),
        }
    }

    /// The V4L2 FourCC.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Mjpeg => *b"MJPG",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            PixelFormat::Yuyv => "yuyv",
            PixelFormat::Mjpeg => "mjpeg",
        }
    }
}

/// V4L2 capture options; unset ones come from the config (size: the calibration's).
#[derive(Debug, Clone, PartialEq)]
pub struct V4lSpec {
    pub device: PathBuf,
    pub size_px: Option<(usize, usize)>,
    pub format: Option<PixelFormat>,
    pub fps: Option<f64>,
}

/// A resolved camera choice.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraSpec {
    None,
    /// The in-process simulator's world at its true pose.
    Sim,
    /// A world file at its start pose composed with the odometry.
    SimWorld(PathBuf),
    V4l(V4lSpec),
    Replay(PathBuf),
}

/// The forms `parse` accepts, for error messages.
pub const ALLOWED_FORMS: &str =
    "none, sim, sim:WORLD, v4l:DEVICE[,WxH][,yuyv|mjpeg][,FPSfps], replay:FILE.mcap";

impl CameraSpec {
    /// Parses the text form; relative paths are joined to `base_dir` (the config's folder,
    /// or `.` for the command line).
    pub fn parse(text: &str, base_dir: &Path) -> Result<Self, String> {
        let text = text.trim();
        let path = |p: &str, what: &str| -> Result<PathBuf, String> {
            if p.is_empty() {
                Err(format!("camera {text:?}: {what} is empty"))
            } else {
                Ok(base_dir.join(p))
            }
        };
        if text == "none" {
            return Ok(CameraSpec::None);
        }
        if text == "sim" {
            return Ok(CameraSpec::Sim);
        }
        if let Some(w) = text.strip_prefix("sim:") {
            return Ok(CameraSpec::SimWorld(path(w, "the world file")?));
        }
        if let Some(f) = text.strip_prefix("replay:") {
            return Ok(CameraSpec::Replay(path(f, "the recording file")?));
        }
        if let Some(rest) = text.strip_prefix("v4l:") {
            let mut parts = rest.split(',');
            let device = parts.next().unwrap_or("");
            if device.is_empty() {
                return Err(format!(
                    "camera {text:?}: the device is empty (e.g. v4l:/dev/video0)"
                ));
            }
            let mut spec = V4lSpec {
                device: PathBuf::from(device),
                size_px: None,
                format: None,
                fps: None,
            };
            for opt in parts {
                let opt = opt.trim();
                if let Some(fps) = opt.strip_suffix("fps") {
                    let v: f64 = fps
                        .parse()
                        .ok()
                        .filter(|v: &f64| v.is_finite() && *v > 0.0)
                        .ok_or_else(|| {
                            format!("camera {text:?}: {opt:?} is not a positive rate like 30fps")
                        })?;
                    spec.fps = Some(v);
                } else if let Some((w, h)) = opt.split_once('x') {
                    let (w, h) = (w.parse::<usize>(), h.parse::<usize>());
                    match (w, h) {
                        (Ok(w), Ok(h)) if w > 0 && h > 0 => spec.size_px = Some((w, h)),
                        _ => {
                            return Err(format!(
                                "camera {text:?}: {opt:?} is not a size like 640x480"
                            ))
                        }
                    }
                } else {
                    spec.format = Some(PixelFormat::parse(opt).map_err(|e| {
                        format!(
                            "camera {text:?}: option {opt:?}: {e}; or a size WxH or a rate FPSfps"
                        )
                    })?);
                }
            }
            return Ok(CameraSpec::V4l(spec));
        }
        Err(format!(
            "camera {text:?} is not a camera: one of {ALLOWED_FORMS}"
        ))
    }

    /// Whether this is no camera at all.
    pub fn is_none(&self) -> bool {
        matches!(self, CameraSpec::None)
    }
}

impl fmt::Display for CameraSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CameraSpec::None => write!(f, "none"),
            CameraSpec::Sim => write!(f, "sim"),
            CameraSpec::SimWorld(p) => write!(f, "sim:{}", p.display()),
            CameraSpec::Replay(p) => write!(f, "replay:{}", p.display()),
            CameraSpec::V4l(v) => {
                write!(f, "v4l:{}", v.device.display())?;
                if let Some((w, h)) = v.size_px {
                    write!(f, ",{w}x{h}")?;
                }
                if let Some(p) = v.format {
                    write!(f, ",{}", p.name())?;
                }
                if let Some(r) = v.fps {
                    write!(f, ",{r}fps")?;
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_form_parses_and_prints_back() {
        let base = Path::new("cfg");
        for (text, want) in [
            ("none", CameraSpec::None),
            ("sim", CameraSpec::Sim),
            ("sim:w.map", CameraSpec::SimWorld("cfg/w.map".into())),
            ("replay:r.mcap", CameraSpec::Replay("cfg/r.mcap".into())),
            (
                "v4l:/dev/video2,320x240,yuyv,15fps",
                CameraSpec::V4l(V4lSpec {
                    device: "/dev/video2".into(),
                    size_px: Some((320, 240)),
                    format: Some(PixelFormat::Yuyv),
                    fps: Some(15.0),
                }),
            ),
        ] {
            let got = CameraSpec::parse(text, base).unwrap();
            assert_eq!(got, want, "{text}");
        }
        let v = CameraSpec::parse("v4l:/dev/video0,mjpeg", base).unwrap();
        assert_eq!(v.to_string(), "v4l:/dev/video0,mjpeg");
        // An absolute path stays absolute.
        assert_eq!(
            CameraSpec::parse("replay:/tmp/x.mcap", base).unwrap(),
            CameraSpec::Replay("/tmp/x.mcap".into())
        );
    }

    #[test]
    fn bad_texts_name_what_is_allowed() {
        let base = Path::new(".");
        let e = CameraSpec::parse("usb:0", base).unwrap_err();
        assert!(e.contains("usb:0") && e.contains(ALLOWED_FORMS), "{e}");
        let e = CameraSpec::parse("v4l:/dev/video0,h264", base).unwrap_err();
        assert!(e.contains("h264") && e.contains("yuyv, mjpeg"), "{e}");
        let e = CameraSpec::parse("v4l:/dev/video0,0x480", base).unwrap_err();
        assert!(e.contains("640x480"), "{e}");
        let e = CameraSpec::parse("v4l:/dev/video0,-3fps", base).unwrap_err();
        assert!(e.contains("30fps"), "{e}");
        assert!(CameraSpec::parse("v4l:", base)
            .unwrap_err()
            .contains("device"));
        assert!(CameraSpec::parse("sim:", base)
            .unwrap_err()
            .contains("world"));
    }
}
