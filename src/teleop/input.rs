//! The evdev input devices of the joystick ([`crate::teleop::joystick`]) and the wheel
//! station ([`crate::teleop::remote::station`]), on the `evdev` crate: [`open`] opens
//! `/dev/input/eventN` (an error names the path and the reason; permission denied hints at
//! the `input` group) and reads every absolute axis's range once from the kernel (EVIOCGABS:
//! minimum, maximum, flat), which the readers take as their defaults; events come in
//! SYN_REPORT frames from `fetch_events`, which resynchronises the state after the kernel
//! dropped events (SYN_DROPPED).
//!
//! The readers see a device only through [`InputDevice`], so a test feeds scripted frames
//! and axis ranges through the same mapping and reader code a device goes through.

use std::path::{Path, PathBuf};

pub use evdev::{AbsoluteAxisCode, EventType, InputEvent, KeyCode};

/// One absolute axis's range as the device reports it (EVIOCGABS) or a flag overrides it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisRange {
    pub min: i32,
    pub max: i32,
    /// Values within `flat` of the centre are noise by the driver's account (0: none).
    pub flat: i32,
}

impl AxisRange {
    /// A range given by a flag (no flat).
    pub fn new(min: i32, max: i32) -> Self {
        Self { min, max, flat: 0 }
    }
}

impl From<evdev::AbsInfo> for AxisRange {
    fn from(info: evdev::AbsInfo) -> Self {
        Self {
            min: info.minimum(),
            max: info.maximum(),
            flat: info.flat(),
        }
    }
}

/// The name of an ABS axis code as in linux/input-event-codes.h (`ABS_X`), for messages.
pub fn axis_name(code: u16) -> String {
    format!("{:?}", AbsoluteAxisCode(code))
}

/// Where a reader's events come from: an evdev device ([`EvdevDevice`]) or a test's script.
pub trait InputDevice: Send {
    /// The range of absolute axis `code`, `None` if the device has no such axis.
    fn axis(&self, code: u16) -> Option<AxisRange>;
    /// Blocks until the device delivers events and hands each to `each`, in order (a frame
    /// ends with its SYN_REPORT). An error means the device is gone (unplugged).
    fn fetch(&mut self, each: &mut dyn FnMut(InputEvent)) -> std::io::Result<()>;
}

/// An opened evdev device with its axis ranges as read at open.
pub struct EvdevDevice {
    device: evdev::Device,
    axes: Vec<(u16, AxisRange)>,
}

impl EvdevDevice {
    /// The device's name as the kernel gives it (EVIOCGNAME).
    pub fn name(&self) -> &str {
        self.device.name().unwrap_or("unnamed device")
    }
}

impl InputDevice for EvdevDevice {
    fn axis(&self, code: u16) -> Option<AxisRange> {
        self.axes.iter().find(|(c, _)| *c == code).map(|(_, r)| *r)
    }

    fn fetch(&mut self, each: &mut dyn FnMut(InputEvent)) -> std::io::Result<()> {
        self.device.fetch_events()?.for_each(each);
        Ok(())
    }
}

/// Why an input device could not be opened; each names the path and the reason (the I/O
/// error is in the message, not a source, so an error chain shows it once).
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error(
        "{}: {error}: this user may not read it; add the user to the `input` group \
         (`sudo usermod -aG input $USER`, then log in again)",
        path.display()
    )]
    PermissionDenied {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error(
        "{}: not an input event device ({error}); give /dev/input/eventN (list them with \
         `ls -l /dev/input/by-id`)",
        path.display()
    )]
    NotAnInputDevice {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: reading its axis ranges (EVIOCGABS): {error}", path.display())]
    AxisRanges {
        path: PathBuf,
        error: std::io::Error,
    },
}

impl OpenError {
    /// The error of opening `path` that failed with `error`.
    pub fn of(path: &Path, error: std::io::Error) -> Self {
        let path = path.to_path_buf();
        // The crate opens the file, then asks for its event types (EVIOCGBIT): a file that
        // is not an input device fails that ioctl with ENOTTY (/dev/null, a regular file).
        match (error.kind(), error.raw_os_error()) {
            (std::io::ErrorKind::PermissionDenied, _) => Self::PermissionDenied { path, error },
            (_, Some(libc::ENOTTY | libc::EINVAL)) => Self::NotAnInputDevice { path, error },
            _ => Self::Io { path, error },
        }
    }
}

/// Opens the evdev device at `path` and reads its absolute axes' ranges.
pub fn open(path: &Path) -> Result<EvdevDevice, OpenError> {
    let device = evdev::Device::open(path).map_err(|e| OpenError::of(path, e))?;
    let axes = device
        .get_absinfo()
        .map_err(|error| OpenError::AxisRanges {
            path: path.to_path_buf(),
            error,
        })?
        .map(|(code, info)| (code.0, AxisRange::from(info)))
        .collect();
    Ok(EvdevDevice { device, axes })
}

/// A scripted device (for tests, through [`crate::runtime::run::RunHooks::joystick`] too):
/// it reports `axes` and delivers `frames` one per fetch (an empty frame is a fetch that
/// waits 20 ms for nothing, a device at rest), then fails (`fail_at_end`, an unplugged
/// device) or stays at rest.
pub struct Scripted {
    pub axes: Vec<(u16, AxisRange)>,
    pub frames: std::collections::VecDeque<Vec<InputEvent>>,
    pub fail_at_end: bool,
}

impl InputDevice for Scripted {
    fn axis(&self, code: u16) -> Option<AxisRange> {
        self.axes.iter().find(|(c, _)| *c == code).map(|(_, r)| *r)
    }

    fn fetch(&mut self, each: &mut dyn FnMut(InputEvent)) -> std::io::Result<()> {
        match self.frames.pop_front() {
            Some(frame) if !frame.is_empty() => frame.into_iter().for_each(each),
            None if self.fail_at_end => return Err(std::io::Error::other("unplugged")),
            _ => std::thread::sleep(std::time::Duration::from_millis(20)),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Opening names the path and the reason: a missing file, and files that are not input
    /// devices (the ioctl fails).
    #[test]
    fn open_errors_name_the_path_and_the_reason() {
        let err = open(Path::new("/nonexistent/event9"))
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("/nonexistent/event9") && err.contains("No such file"),
            "{err}"
        );
        let err = open(Path::new("/dev/null")).err().unwrap();
        assert!(matches!(err, OpenError::NotAnInputDevice { .. }), "{err}");
        assert!(
            err.to_string()
                .contains("/dev/null: not an input event device"),
            "{err}"
        );
        let file = tempfile::NamedTempFile::new().unwrap();
        let err = open(file.path()).err().unwrap();
        assert!(matches!(err, OpenError::NotAnInputDevice { .. }), "{err}");
    }

    #[test]
    fn permission_denied_hints_at_the_input_group() {
        // As root here, no open is refused: the error of EACCES as the crate returns it.
        let err = OpenError::of(
            Path::new("/dev/input/event3"),
            std::io::Error::from_raw_os_error(libc::EACCES),
        );
        assert!(matches!(err, OpenError::PermissionDenied { .. }), "{err}");
        let err = err.to_string();
        assert!(err.starts_with("/dev/input/event3: "), "{err}");
        assert!(err.contains("`input` group"), "{err}");
    }

    #[test]
    fn axis_names_follow_the_kernel_header() {
        assert_eq!(axis_name(0x00), "ABS_X");
        assert_eq!(axis_name(0x02), "ABS_Z");
    }
}
