//! What a V4L2 camera offers, and whether that fits the calibration: the formats it lists
//! (`VIDIOC_ENUM_FMT`), the frame sizes of each (`VIDIOC_ENUM_FRAMESIZES`, discrete or
//! stepwise), judged against the size the calibration was made at and the pixel format the
//! config asks for. The judgement is a pure function of those lists ([`judge`]), so it is
//! tested without a camera; [`query`] reads the lists from a device.

use crate::camera::spec::PixelFormat;

/// Frame sizes of one format, as a driver lists them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sizes {
    Discrete {
        width_px: u32,
        height_px: u32,
    },
    /// Every size from min to max in steps (`CONTINUOUS` is step 1).
    Stepwise {
        min_width_px: u32,
        max_width_px: u32,
        step_width_px: u32,
        min_height_px: u32,
        max_height_px: u32,
        step_height_px: u32,
    },
}

impl Sizes {
    pub fn contains(&self, (w, h): (u32, u32)) -> bool {
        let on_grid = |v: u32, min: u32, max: u32, step: u32| {
            (min..=max).contains(&v) && (v - min) % step.max(1) == 0
        };
        match *self {
            Sizes::Discrete {
                width_px,
                height_px,
            } => (width_px, height_px) == (w, h),
            Sizes::Stepwise {
                min_width_px,
                max_width_px,
                step_width_px,
                min_height_px,
                max_height_px,
                step_height_px,
            } => {
                on_grid(w, min_width_px, max_width_px, step_width_px)
                    && on_grid(h, min_height_px, max_height_px, step_height_px)
            }
        }
    }

    fn describe(&self) -> String {
        match *self {
            Sizes::Discrete {
                width_px,
                height_px,
            } => format!("{width_px}x{height_px}"),
            Sizes::Stepwise {
                min_width_px,
                max_width_px,
                min_height_px,
                max_height_px,
                ..
            } => format!("{min_width_px}x{min_height_px} to {max_width_px}x{max_height_px}"),
        }
    }
}

/// One pixel format a device offers and its sizes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Offered {
    pub fourcc: [u8; 4],
    pub description: String,
    pub sizes: Vec<Sizes>,
}

impl Offered {
    fn decodable(&self) -> Option<PixelFormat> {
        [PixelFormat::Mjpeg, PixelFormat::Yuyv]
            .into_iter()
            .find(|f| f.fourcc() == self.fourcc)
    }

    fn fourcc_text(&self) -> String {
        String::from_utf8_lossy(&self.fourcc).trim().to_string()
    }
}

/// What [`judge`] found wrong, as the check it belongs to.
#[derive(Debug, Clone, PartialEq)]
pub enum OfferProblem {
    /// No format we decode: the camera check fails.
    NoDecodableFormat { detail: String, fix: String },
    /// Decodable formats, none at the calibration's size: the calibration check fails.
    SizeNotOffered { detail: String, fix: String },
    /// The size is offered, but not in the configured format: the camera check fails.
    WrongFormat { detail: String, fix: String },
}

/// The decodable formats and their sizes, for messages: `MJPG 640x480, 1280x720; YUYV …`.
pub fn describe_offer(offered: &[Offered]) -> String {
    let parts: Vec<String> = offered
        .iter()
        .map(|o| {
            let sizes: Vec<String> = o.sizes.iter().map(Sizes::describe).collect();
            format!("{} {}", o.fourcc_text(), sizes.join(", "))
        })
        .collect();
    if parts.is_empty() {
        "no formats".into()
    } else {
        parts.join("; ")
    }
}

/// The format a run would use to get `want_px` from a camera offering `offered`, asked for
/// `format` (`camera.format` or the source's own): `format` itself, or the problem.
pub fn judge(
    offered: &[Offered],
    want_px: (u32, u32),
    format: PixelFormat,
) -> Result<PixelFormat, OfferProblem> {
    let decodable: Vec<&Offered> = offered.iter().filter(|o| o.decodable().is_some()).collect();
    let (w, h) = want_px;
    if decodable.is_empty() {
        let listed: Vec<String> = offered
            .iter()
            .map(|o| format!("{} ({})", o.fourcc_text(), o.description))
            .collect();
        return Err(OfferProblem::NoDecodableFormat {
            detail: format!(
                "offers {} and omnipilot decodes only {}",
                if listed.is_empty() {
                    "no capture format".to_string()
                } else {
                    listed.join(", ")
                },
                PixelFormat::ALLOWED
            ),
            fix: "use a UVC camera (they all deliver YUYV, most also MJPEG); \
                  `v4l2-ctl --list-formats-ext -d DEVICE` lists what a camera offers"
                .into(),
        });
    }
    let at_size: Vec<PixelFormat> = decodable
        .iter()
        .filter(|o| o.sizes.iter().any(|s| s.contains(want_px)))
        .filter_map(|o| o.decodable())
        .collect();
    if at_size.contains(&format) {
        return Ok(format);
    }
    if let Some(other) = at_size.first() {
        return Err(OfferProblem::WrongFormat {
            detail: format!(
                "offers {w}x{h} in {} but not in {} (the configured format)",
                other.name(),
                format.name()
            ),
            fix: format!(
                "set camera.format = \"{}\" in the config (or add ,{} to camera.source)",
                other.name(),
                other.name()
            ),
        });
    }
    Err(OfferProblem::SizeNotOffered {
        detail: format!(
            "the calibration is for {w}x{h}, and the camera does not offer that size: it \
             offers {}",
            describe_offer(
                &decodable
                    .iter()
                    .map(|o| (*o).clone())
                    .collect::<Vec<Offered>>()
            )
        ),
        fix: "calibrate the camera at one of the sizes it offers (calib/README.md, \
              /usr/share/omnipilot/calib/README.md when installed) and point camera.calib at \
              that rig.toml; a calibration does not carry over to another resolution"
            .into(),
    })
}

/// Reads what the V4L2 device at `path` offers: its card name and every capture format
/// with its sizes.
#[cfg(feature = "v4l")]
pub fn query(path: &std::path::Path) -> Result<(String, Vec<Offered>), String> {
    use v4l::framesize::FrameSizeEnum;
    use v4l::video::Capture;
    let dev = v4l::Device::with_path(path).map_err(|e| format!("cannot open: {e}"))?;
    let caps = dev
        .query_caps()
        .map_err(|e| format!("not a V4L2 device (VIDIOC_QUERYCAP: {e})"))?;
    if !caps
        .capabilities
        .contains(v4l::capability::Flags::VIDEO_CAPTURE)
    {
        return Err(format!(
            "{} ({}) is not a capture device (a UVC camera's second node carries metadata: \
             use the first, usually the lower number)",
            caps.card, caps.driver
        ));
    }
    let formats = dev
        .enum_formats()
        .map_err(|e| format!("cannot list its formats: {e}"))?;
    let mut offered = Vec::new();
    for f in formats {
        let sizes = dev
            .enum_framesizes(f.fourcc)
            .unwrap_or_default()
            .into_iter()
            .map(|s| match s.size {
                FrameSizeEnum::Discrete(d) => Sizes::Discrete {
                    width_px: d.width,
                    height_px: d.height,
                },
                FrameSizeEnum::Stepwise(s) => Sizes::Stepwise {
                    min_width_px: s.min_width,
                    max_width_px: s.max_width,
                    step_width_px: s.step_width,
                    min_height_px: s.min_height,
                    max_height_px: s.max_height,
                    step_height_px: s.step_height,
                },
            })
            .collect();
        offered.push(Offered {
            fourcc: f.fourcc.repr,
            description: f.description,
            sizes,
        });
    }
    Ok((caps.card, offered))
}

#[cfg(not(feature = "v4l"))]
pub fn query(_path: &std::path::Path) -> Result<(String, Vec<Offered>), String> {
    Err(
        "this omnipilot was built without V4L2 support: rebuild with the cargo feature \
         `v4l` (on by default; needs libclang-dev)"
            .into(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn discrete(w: u32, h: u32) -> Sizes {
        Sizes::Discrete {
            width_px: w,
            height_px: h,
        }
    }

    fn offered(fourcc: &[u8; 4], sizes: Vec<Sizes>) -> Offered {
        Offered {
            fourcc: *fourcc,
            description: String::from_utf8_lossy(fourcc).into(),
            sizes,
        }
    }

    #[test]
    fn the_configured_format_at_the_calibrated_size_passes() {
        let cam = [
            offered(b"MJPG", vec![discrete(1280, 720), discrete(640, 480)]),
            offered(b"YUYV", vec![discrete(640, 480)]),
        ];
        assert_eq!(
            judge(&cam, (640, 480), PixelFormat::Mjpeg),
            Ok(PixelFormat::Mjpeg)
        );
        assert_eq!(
            judge(&cam, (640, 480), PixelFormat::Yuyv),
            Ok(PixelFormat::Yuyv)
        );
    }

    #[test]
    fn a_size_only_in_the_other_format_says_which_format_to_set() {
        let cam = [
            offered(b"MJPG", vec![discrete(1280, 720)]),
            offered(b"YUYV", vec![discrete(640, 480)]),
        ];
        match judge(&cam, (640, 480), PixelFormat::Mjpeg) {
            Err(OfferProblem::WrongFormat { fix, .. }) => {
                assert!(fix.contains("camera.format = \"yuyv\""), "{fix}")
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_calibration_for_a_size_the_camera_lacks_lists_the_offered_sizes() {
        let cam = [offered(
            b"MJPG",
            vec![discrete(1280, 720), discrete(320, 240)],
        )];
        match judge(&cam, (640, 480), PixelFormat::Mjpeg) {
            Err(OfferProblem::SizeNotOffered { detail, fix }) => {
                assert!(detail.contains("MJPG 1280x720, 320x240"), "{detail}");
                assert!(fix.contains("calibrate"), "{fix}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn only_undecodable_formats_fail_the_camera() {
        let cam = [offered(b"H264", vec![discrete(640, 480)])];
        assert!(matches!(
            judge(&cam, (640, 480), PixelFormat::Mjpeg),
            Err(OfferProblem::NoDecodableFormat { .. })
        ));
        assert!(matches!(
            judge(&[], (640, 480), PixelFormat::Mjpeg),
            Err(OfferProblem::NoDecodableFormat { .. })
        ));
    }

    #[test]
    fn stepwise_sizes_hold_the_sizes_on_their_grid() {
        let s = Sizes::Stepwise {
            min_width_px: 160,
            max_width_px: 1280,
            step_width_px: 16,
            min_height_px: 120,
            max_height_px: 960,
            step_height_px: 8,
        };
        assert!(s.contains((640, 480)));
        assert!(!s.contains((641, 480)));
        assert!(!s.contains((1296, 480)));
        // A step of 0 (a buggy driver) is read as 1.
        let c = Sizes::Stepwise {
            min_width_px: 1,
            max_width_px: 2000,
            step_width_px: 0,
            min_height_px: 1,
            max_height_px: 2000,
            step_height_px: 0,
        };
        assert!(c.contains((641, 479)));
    }
}
