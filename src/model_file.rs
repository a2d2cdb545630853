//! Versioned JSON model files (DESIGN "Formats"): the one loader and writer every model
//! kind uses — SEDS systems and networks (`learn::model`), speed laws (`learn::behavior`)
//! and PCA eigen-images (`perception::pca`). It sits with the shared types at the bottom
//! of the crate because the PCA file belongs to `perception`, which is below `learn`.
//!
//! A file is one JSON object holding `format_version` and `kind` beside the keys of its
//! kind. [`VersionedModel::load`] reads at most [`MAX_FILE_BYTES`] (64 MiB: the largest
//! file we write, a 64 × 64 PCA with 20 components, holds 86,016 numbers at ≈ 28 bytes each
//! in pretty JSON, ≈ 2.4 MB; so a wrong path such as a recording or `/dev/zero` is refused
//! after reading at most the limit), parses the two
//! header keys first (a file of another kind or version is refused as such, not as a
//! missing key), then the whole file through `serde_path_to_error` (a bad field names its
//! key path, e.g. `components[0].a[1][0]`), then runs the kind's `validate` (dimensions,
//! finite values, positive-definite covariances, …). Every refusal reads
//! `<file>: <key path>: <reason>`. [`VersionedModel::save`] validates, then writes pretty
//! JSON and a newline, f64 in shortest round-trip form. serde_json's parser (built without
//! its `float_roundtrip` feature) reads most values back exactly and the rest within one
//! ulp (a re-saved shipped model differs in a few last digits); the exact parser is not
//! enabled because it would move the loaded parameters of the shipped models by that ulp.

use std::io::Read;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Largest model file read (see the module doc).
pub const MAX_FILE_BYTES: u64 = 64 << 20;

/// Reading a text file with a size limit.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: larger than {max_bytes} bytes, the most this kind of file may hold")]
    TooLarge { path: String, max_bytes: u64 },
}

/// The text of `path`, refused once it exceeds `max_bytes`: a regular file by its length
/// before reading, anything else (a device, a pipe) after reading `max_bytes + 1` bytes, so
/// memory stays bounded either way.
pub fn read_text_limited(path: &Path, max_bytes: u64) -> Result<String, ReadError> {
    let name = || path.display().to_string();
    let io = |source| ReadError::Io {
        path: name(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let too_large = || ReadError::TooLarge {
        path: name(),
        max_bytes,
    };
    let meta = file.metadata().map_err(io)?;
    if meta.is_file() && meta.len() > max_bytes {
        return Err(too_large());
    }
    let mut text = String::new();
    file.take(max_bytes + 1)
        .read_to_string(&mut text)
        .map_err(io)?;
    if text.len() as u64 > max_bytes {
        return Err(too_large());
    }
    Ok(text)
}

/// Why a model file was refused; `E` is the kind's validation error.
#[derive(Debug, thiserror::Error)]
pub enum ModelFileError<E: std::error::Error + 'static> {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("cannot write {path}: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {at}: {message}")]
    Parse {
        path: String,
        /// The JSON key path of the first error (`top level` for the object itself).
        at: String,
        message: String,
    },
    #[error("{path}: format_version: {found} is not supported (this build reads {expected} of {kind:?})")]
    Version {
        path: String,
        found: u32,
        expected: u32,
        kind: &'static str,
    },
    #[error("{path}: kind: {found:?} is not supported (expected {expected})")]
    Kind {
        path: String,
        found: String,
        /// The kind (or the list of kinds) this loader reads.
        expected: &'static str,
    },
    #[error("{path}: {reason}")]
    Invalid {
        path: String,
        #[source]
        reason: E,
    },
}

impl<E: std::error::Error + 'static> ModelFileError<E> {
    /// The validation error, when the file parsed but its content was refused.
    pub fn reason(&self) -> Option<&E> {
        match self {
            Self::Invalid { reason, .. } => Some(reason),
            _ => None,
        }
    }

    /// The same error with its validation reason converted (a loader of several kinds
    /// reports them in one error type).
    pub fn map_reason<F: std::error::Error + 'static>(
        self,
        f: impl FnOnce(E) -> F,
    ) -> ModelFileError<F> {
        match self {
            Self::Read(e) => ModelFileError::Read(e),
            Self::Write { path, source } => ModelFileError::Write { path, source },
            Self::Parse { path, at, message } => ModelFileError::Parse { path, at, message },
            Self::Version {
                path,
                found,
                expected,
                kind,
            } => ModelFileError::Version {
                path,
                found,
                expected,
                kind,
            },
            Self::Kind {
                path,
                found,
                expected,
            } => ModelFileError::Kind {
                path,
                found,
                expected,
            },
            Self::Invalid { path, reason } => ModelFileError::Invalid {
                path,
                reason: f(reason),
            },
        }
    }
}

/// The two keys every model file starts with.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct Header {
    pub format_version: u32,
    pub kind: String,
}

impl Header {
    /// Reads only `format_version` and `kind` of `text` (other keys are skipped).
    pub fn parse<E: std::error::Error>(
        text: &str,
        origin: &str,
    ) -> Result<Self, ModelFileError<E>> {
        parse(text, origin)
    }
}

/// Deserialises `text` as a `T`, naming the key path of the first error.
pub fn parse<T: DeserializeOwned, E: std::error::Error>(
    text: &str,
    origin: &str,
) -> Result<T, ModelFileError<E>> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let at = e.path().to_string();
        ModelFileError::Parse {
            path: origin.to_string(),
            at: if at == "." { "top level".into() } else { at },
            message: e.into_inner().to_string(),
        }
    })
}

/// A versioned JSON model file (see the module doc). A kind implements the constants,
/// [`header`](Self::header) and [`validate`](Self::validate); loading and saving are
/// shared.
pub trait VersionedModel: Serialize + DeserializeOwned {
    /// The `kind` key of this file.
    const KIND: &'static str;
    /// The only `format_version` this build reads and writes.
    const FORMAT_VERSION: u32;
    /// Why a parsed file's content is refused.
    type Invalid: std::error::Error + Send + Sync + 'static;

    /// `format_version` and `kind` as this value holds them.
    fn header(&self) -> (u32, &str);

    /// The content checks of the kind (dimensions, finite values, …); the header is
    /// checked by the loader.
    fn validate(&self) -> Result<(), Self::Invalid>;

    /// The header checks for a file named `origin`.
    fn check_header(
        format_version: u32,
        kind: &str,
        origin: &str,
    ) -> Result<(), ModelFileError<Self::Invalid>> {
        if kind != Self::KIND {
            return Err(ModelFileError::Kind {
                path: origin.to_string(),
                found: kind.to_string(),
                expected: Self::KIND,
            });
        }
        if format_version != Self::FORMAT_VERSION {
            return Err(ModelFileError::Version {
                path: origin.to_string(),
                found: format_version,
                expected: Self::FORMAT_VERSION,
                kind: Self::KIND,
            });
        }
        Ok(())
    }

    /// The header and the content checks of a value, refusals named by `origin`.
    fn check(&self, origin: &str) -> Result<(), ModelFileError<Self::Invalid>> {
        let (version, kind) = self.header();
        Self::check_header(version, kind, origin)?;
        self.validate().map_err(|reason| ModelFileError::Invalid {
            path: origin.to_string(),
            reason,
        })
    }

    /// Parses and checks JSON text; `origin` names the source in errors.
    fn from_json(text: &str, origin: &str) -> Result<Self, ModelFileError<Self::Invalid>> {
        let header = Header::parse(text, origin)?;
        Self::check_header(header.format_version, &header.kind, origin)?;
        let file: Self = parse(text, origin)?;
        file.check(origin)?;
        Ok(file)
    }

    /// Reads (at most [`MAX_FILE_BYTES`]), parses and checks `path`.
    fn load(path: &Path) -> Result<Self, ModelFileError<Self::Invalid>> {
        let text = read_text_limited(path, MAX_FILE_BYTES)?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// Checks, then writes pretty JSON and a newline.
    fn save(&self, path: &Path) -> Result<(), ModelFileError<Self::Invalid>> {
        let origin = path.display().to_string();
        self.check(&origin)?;
        let write = |source| ModelFileError::Write {
            path: origin.clone(),
            source,
        };
        let text = serde_json::to_string_pretty(self).map_err(|e| write(e.into()))?;
        std::fs::write(path, text + "\n").map_err(write)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minimal kind: a list of positive numbers.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Weights {
        format_version: u32,
        kind: String,
        values: Vec<f64>,
    }

    #[derive(Debug, thiserror::Error, PartialEq)]
    #[error("values[{index}] must be positive")]
    struct NotPositive {
        index: usize,
    }

    impl VersionedModel for Weights {
        const KIND: &'static str = "weights";
        const FORMAT_VERSION: u32 = 3;
        type Invalid = NotPositive;
        fn header(&self) -> (u32, &str) {
            (self.format_version, &self.kind)
        }
        fn validate(&self) -> Result<(), NotPositive> {
            match self.values.iter().position(|v| !(*v > 0.0)) {
                Some(index) => Err(NotPositive { index }),
                None => Ok(()),
            }
        }
    }

    fn weights(values: &[f64]) -> Weights {
        Weights {
            format_version: 3,
            kind: "weights".into(),
            values: values.to_vec(),
        }
    }

    #[test]
    fn save_then_load_returns_the_same_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.json");
        // Values without a short decimal form that the parser reads back exactly (see the
        // module doc for the ones it does not).
        let w = weights(&[0.1 + 0.2, 1.0 / 3.0, 6.02e23, f64::MIN_POSITIVE]);
        w.save(&path).unwrap();
        let back = Weights::load(&path).unwrap();
        for (a, b) in back.values.iter().zip(&w.values) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, serde_json::to_string_pretty(&w).unwrap() + "\n");
    }

    #[test]
    fn refusals_name_the_file_the_key_path_and_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.json");
        let name = path.display().to_string();
        let refused = |text: &str| {
            std::fs::write(&path, text).unwrap();
            Weights::load(&path).unwrap_err().to_string()
        };
        let cases = [
            (
                r#"{"format_version": 3, "kind": "weights", "values": [1, "x"]}"#,
                "values[1]: invalid type: string \"x\", expected f64".to_string(),
            ),
            (
                r#"{"format_version": 3, "kind": "weights", "values": [1], "extra": 0}"#,
                "extra: unknown field `extra`".into(),
            ),
            (
                r#"{"format_version": 4, "kind": "weights", "values": [1]}"#,
                "format_version: 4 is not supported (this build reads 3 of \"weights\")".into(),
            ),
            (
                r#"{"format_version": 1, "kind": "pca", "values": [1]}"#,
                "kind: \"pca\" is not supported (expected weights)".into(),
            ),
            (
                r#"{"kind": "weights", "values": [1]}"#,
                "top level: missing field `format_version`".into(),
            ),
            (
                r#"{"format_version": 3, "kind": "weights", "values": [1, 0]}"#,
                "values[1] must be positive".into(),
            ),
        ];
        for (text, reason) in cases {
            let e = refused(text);
            assert!(e.starts_with(&format!("{name}: {reason}")), "{e:?}");
        }
        std::fs::write(
            &path,
            r#"{"format_version": 3, "kind": "weights", "values": [-1]}"#,
        )
        .unwrap();
        let e = Weights::load(&path).unwrap_err();
        assert_eq!(e.reason(), Some(&NotPositive { index: 0 }));
        // Saving checks too, and writes nothing.
        let other = dir.path().join("bad.json");
        assert!(weights(&[1.0, -2.0]).save(&other).is_err());
        assert!(!other.exists());
    }

    #[test]
    fn oversized_files_and_devices_are_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.json");
        std::fs::write(&path, vec![b' '; 100]).unwrap();
        let e = read_text_limited(&path, 99).unwrap_err();
        assert!(
            matches!(e, ReadError::TooLarge { max_bytes: 99, .. }),
            "{e}"
        );
        assert!(e.to_string().starts_with(&path.display().to_string()));
        assert_eq!(read_text_limited(&path, 100).unwrap().len(), 100);
        // A device has no length: reading stops one byte past the limit.
        let e = read_text_limited(Path::new("/dev/zero"), 1 << 16).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/dev/zero: larger than 65536 bytes"),
            "{e}"
        );
        let e = Weights::load(Path::new("/dev/zero")).unwrap_err();
        assert!(
            matches!(&e, ModelFileError::Read(ReadError::TooLarge { max_bytes, .. }) if *max_bytes == MAX_FILE_BYTES),
            "{e}"
        );
        let e = Weights::load(&dir.path().join("missing.json")).unwrap_err();
        assert!(e.to_string().starts_with("cannot read "), "{e}");
    }
}
