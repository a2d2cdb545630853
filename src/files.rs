//! Reading the files a user names (worlds, calibrations, rig files, configs, images,
//! recordings) through one bounded reader: a path that is not a regular file (`/dev/zero`,
//! a FIFO, a directory) or a file above its kind's size limit is refused with the path, the
//! size and the limit, before anything is allocated for it. Without this, `--world
//! /dev/zero` grew until the kernel killed the process.
//!
//! The limits are far above any real file of the kind and far below the machine's memory:
//! the largest shipped world is 5 KiB (a 100 000-wall world, the most `sim::world` accepts,
//! is about 6 MiB of TOML), a `calib_results.txt` about 2 KiB, a config 4 KiB, a 640×480
//! PNG under 1 MiB, a 90 s recording with the camera about 60 MiB.

use std::io::Read;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// A kind of user file: its name in messages and the largest size accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileKind {
    pub name: &'static str,
    pub limit_bytes: u64,
}

const MIB: u64 = 1024 * 1024;

pub const WORLD: FileKind = FileKind {
    name: "world file",
    limit_bytes: 16 * MIB,
};
pub const CALIBRATION: FileKind = FileKind {
    name: "calibration file",
    limit_bytes: MIB,
};
pub const RIG: FileKind = FileKind {
    name: "rig file",
    limit_bytes: MIB,
};
pub const CONFIG: FileKind = FileKind {
    name: "config file",
    limit_bytes: MIB,
};
pub const IMAGE: FileKind = FileKind {
    name: "image",
    limit_bytes: 64 * MIB,
};
pub const LIVE_TOKEN: FileKind = FileKind {
    name: "live-view token file",
    limit_bytes: 4096,
};
pub const RECORDING: FileKind = FileKind {
    name: "recording",
    limit_bytes: 4096 * MIB,
};

/// Why a user file was not read.
#[derive(Debug, Error)]
pub enum FileError {
    #[error("cannot read {} {}: {source}", kind.name, path.display())]
    Io {
        kind: FileKind,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{} {}: {}", kind.name, path.display(), not_regular_reason(*kind, what))]
    NotRegular {
        kind: FileKind,
        path: PathBuf,
        what: &'static str,
    },
    #[error("{} {}: {}", kind.name, path.display(), too_large_reason(*kind, *size_bytes))]
    TooLarge {
        kind: FileKind,
        path: PathBuf,
        size_bytes: u64,
    },
    #[error("{} {}: not UTF-8 text (byte {valid_up_to} is not)", kind.name, path.display())]
    NotText {
        kind: FileKind,
        path: PathBuf,
        valid_up_to: usize,
    },
}

fn not_regular_reason(kind: FileKind, what: &str) -> String {
    format!(
        "is {what}, not a regular file; allowed is a regular file of at most {}",
        show_size(kind.limit_bytes)
    )
}

fn too_large_reason(kind: FileKind, size_bytes: u64) -> String {
    format!(
        "is {size_bytes} bytes; allowed is at most {} for a {}",
        show_size(kind.limit_bytes),
        kind.name
    )
}

fn show_size(bytes: u64) -> String {
    if bytes >= MIB && bytes % MIB == 0 {
        format!("{} MiB", bytes / MIB)
    } else {
        format!("{bytes} bytes")
    }
}

impl FileError {
    /// The reason without the path, for error types that name the path themselves.
    fn reason(&self) -> String {
        match self {
            Self::Io { source, .. } => source.to_string(),
            Self::NotRegular { kind, what, .. } => not_regular_reason(*kind, what),
            Self::TooLarge {
                kind, size_bytes, ..
            } => too_large_reason(*kind, *size_bytes),
            Self::NotText { valid_up_to, .. } => {
                format!("not UTF-8 text (byte {valid_up_to} is not)")
            }
        }
    }
}

/// For error enums that carry an `io::Error` beside the path: the reason as the message,
/// the original kind for I/O errors.
impl From<FileError> for std::io::Error {
    fn from(e: FileError) -> Self {
        match e {
            FileError::Io { source, .. } => source,
            other => std::io::Error::new(std::io::ErrorKind::InvalidData, other.reason()),
        }
    }
}

fn describe(ft: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if ft.is_dir() {
        "a directory"
    } else if ft.is_char_device() {
        "a character device"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_fifo() {
        "a FIFO"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// The bytes of the regular file `path`, at most `kind.limit_bytes` of them.
pub fn read(path: &Path, kind: FileKind) -> Result<Vec<u8>, FileError> {
    let io = |source| FileError::Io {
        kind,
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    // The type and size of what was opened, not of what the path named a moment before.
    let meta = file.metadata().map_err(io)?;
    if !meta.file_type().is_file() {
        return Err(FileError::NotRegular {
            kind,
            path: path.to_owned(),
            what: describe(meta.file_type()),
        });
    }
    let too_large = |size_bytes| FileError::TooLarge {
        kind,
        path: path.to_owned(),
        size_bytes,
    };
    if meta.len() > kind.limit_bytes {
        return Err(too_large(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    // A file that grows while it is read stops at the limit plus one byte.
    file.take(kind.limit_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > kind.limit_bytes {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

/// The text of the regular file `path` (UTF-8), at most `kind.limit_bytes` long.
pub fn read_text(path: &Path, kind: FileKind) -> Result<String, FileError> {
    String::from_utf8(read(path, kind)?).map_err(|e| FileError::NotText {
        kind,
        path: path.to_owned(),
        valid_up_to: e.utf8_error().valid_up_to(),
    })
}

/// [`read_text`] for callers whose errors carry an `io::Error` and name the path themselves.
pub fn read_to_string(path: &Path, kind: FileKind) -> std::io::Result<String> {
    Ok(read_text(path, kind)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_directories_and_oversized_files_are_refused_with_path_and_limit() {
        let e = read(Path::new("/dev/zero"), WORLD).unwrap_err().to_string();
        assert!(
            e.contains("/dev/zero") && e.contains("character device") && e.contains("16 MiB"),
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let e = read(dir.path(), CONFIG).unwrap_err().to_string();
        assert!(
            e.contains("a directory") && e.contains("config file"),
            "{e}"
        );
        let big = dir.path().join("big.toml");
        std::fs::write(&big, vec![b'#'; (MIB + 1) as usize]).unwrap();
        let e = read(&big, CALIBRATION).unwrap_err().to_string();
        assert!(
            e.contains("big.toml") && e.contains("1048577 bytes") && e.contains("at most 1 MiB"),
            "{e}"
        );
        let ok = dir.path().join("ok.txt");
        std::fs::write(&ok, "héllo").unwrap();
        assert_eq!(read_text(&ok, CONFIG).unwrap(), "héllo");
        std::fs::write(&ok, [b'a', 0xFF]).unwrap();
        let e = read_text(&ok, CONFIG).unwrap_err().to_string();
        assert!(e.contains("UTF-8") && e.contains("byte 1"), "{e}");
        let e = read(&dir.path().join("none"), IMAGE)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot read image") && e.contains("none"), "{e}");
    }

    #[test]
    fn the_io_form_keeps_the_reason_without_the_path() {
        let e = read_to_string(Path::new("/dev/zero"), CONFIG).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData);
        let s = e.to_string();
        assert!(
            s.contains("character device") && !s.contains("/dev/zero"),
            "{s}"
        );
    }
}
