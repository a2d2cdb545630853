//! The one secret every listening port of omnipilot checks: the live view (`--live`), the
//! browser teaching station (`--teleop web`), the steering-wheel station's TCP port
//! (`--teleop remote:`) and the gesture stream (`--teleop gesture:`). A token is made here
//! ([`random_token`]: 128 bits as 32 hex digits), read from a file (first line), or made
//! and written to a missing file with mode 0600 ([`load_or_create`]), checked for length
//! and URL-safe characters ([`check_token`]: it travels in query strings unescaped), and
//! compared in a time that does not depend on where two strings differ ([`same_secret`]).

use std::io::Write;
use std::path::Path;

/// Shortest token accepted (characters).
pub const MIN_TOKEN_CHARS: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    #[error("the token from {from} has {chars} characters; use at least {MIN_TOKEN_CHARS}")]
    TooShort { from: String, chars: usize },
    #[error(
        "the token from {from} has characters a URL query would escape; use letters, digits \
         and - . _ ~"
    )]
    NotUrlSafe { from: String },
    #[error(transparent)]
    File(#[from] crate::files::FileError),
    #[error("creating the token file {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
}

/// A fresh random token: 32 hex digits (128 bits from the OS-seeded generator).
pub fn random_token() -> String {
    use rand::Rng;
    let mut rng = rand::rng();
    (0..16)
        .map(|_| format!("{:02x}", rng.random::<u8>()))
        .collect()
}

/// Checks a token given by the user (`from` names where it came from in the error).
pub fn check_token(token: &str, from: &str) -> Result<(), SecretError> {
    let chars = token.chars().count();
    if chars < MIN_TOKEN_CHARS {
        return Err(SecretError::TooShort {
            from: from.to_string(),
            chars,
        });
    }
    if !token
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "-._~".contains(c))
    {
        return Err(SecretError::NotUrlSafe {
            from: from.to_string(),
        });
    }
    Ok(())
}

/// Whether `a` and `b` are equal, in a time that does not depend on where they differ
/// (only on the length of `a`).
pub fn same_secret(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    let mut diff = u8::from(a.len() != b.len());
    for (i, x) in a.iter().enumerate() {
        diff |= x ^ b.get(i).copied().unwrap_or(!x);
    }
    diff == 0
}

/// The value of `key` in a URL query (`a=1&token=…`), percent-decoding not needed for the
/// hex and URL-safe tokens this server hands out.
pub fn query_value<'q>(query: &'q str, key: &str) -> Option<&'q str> {
    query
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .find_map(|(k, v)| (k == key).then_some(v))
}

/// The token in the first line of `path`, checked.
pub fn read_token_file(path: &Path) -> Result<String, SecretError> {
    let text = crate::files::read_text(path, crate::files::LIVE_TOKEN)?;
    let token = text.lines().next().unwrap_or("").trim().to_string();
    check_token(&token, &path.display().to_string())?;
    Ok(token)
}

/// The token of `path`; if the file does not exist, a fresh one written to it (created
/// with mode 0600, never overwriting a file that appeared meanwhile). The flag says
/// whether the file was created.
pub fn load_or_create(path: &Path) -> Result<(String, bool), SecretError> {
    use std::os::unix::fs::OpenOptionsExt;
    if path.exists() {
        return Ok((read_token_file(path)?, false));
    }
    let token = random_token();
    let create = |e| SecretError::Create {
        path: path.display().to_string(),
        source: e,
    };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(create)?;
    writeln!(f, "{token}").map_err(create)?;
    f.sync_all().map_err(create)?;
    Ok((token, true))
}

/// Where a port's token came from, to tell the user how to connect without printing a
/// secret that is kept in a file or the environment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TokenSource {
    /// Read from (or created in) this file.
    File(std::path::PathBuf),
    /// Read from this environment variable.
    Env(&'static str),
    /// Made up at start: printed, as no one else knows it.
    Random,
}

/// The token of a listening port: from `file` (created 0600 if `create_missing` and it
/// does not exist), else the environment variable `env` if given and set, else a random
/// one.
pub fn resolve(
    file: Option<&Path>,
    create_missing: bool,
    env: Option<&'static str>,
) -> Result<(String, TokenSource), SecretError> {
    if let Some(path) = file {
        let token = if create_missing {
            load_or_create(path)?.0
        } else {
            read_token_file(path)?
        };
        return Ok((token, TokenSource::File(path.to_path_buf())));
    }
    if let Some(var) = env {
        if let Ok(token) = std::env::var(var) {
            check_token(&token, &format!("${var}"))?;
            return Ok((token, TokenSource::Env(var)));
        }
    }
    Ok((random_token(), TokenSource::Random))
}

impl TokenSource {
    /// What to write where the token goes in a URL or a command: the token itself when it
    /// was made up, else where to find it.
    pub fn shown(&self, token: &str) -> String {
        match self {
            TokenSource::File(p) => format!("<the token in {}>", p.display()),
            TokenSource::Env(v) => format!("${v}"),
            TokenSource::Random => token.to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_long_url_safe_and_compared_whole() {
        let t = random_token();
        assert_eq!(t.len(), 32);
        check_token(&t, "test").unwrap();
        assert_ne!(t, random_token());
        assert!(same_secret(&t, &t.clone()));
        assert_eq!(query_value("a=1&token=xyz", "token"), Some("xyz"));
        assert_eq!(query_value("tokens=xyz", "token"), None);
        assert!(!same_secret(&t, &t[..31]));
        assert!(!same_secret(&t[..31], &t));
        assert!(!same_secret(&t, ""));
        let mut other = t.clone().into_bytes();
        other[31] = if other[31] == b'0' { b'1' } else { b'0' };
        assert!(!same_secret(&t, std::str::from_utf8(&other).unwrap()));
        let e = check_token("short", "FILE").unwrap_err().to_string();
        assert!(e.contains("FILE") && e.contains("16"), "{e}");
        let e = check_token("spaces are not ok here", "FILE").unwrap_err();
        assert!(matches!(e, SecretError::NotUrlSafe { .. }), "{e}");
    }

    /// A missing file is created 0600 with a fresh token that later loads read back; a
    /// file with a short token is refused, naming it.
    #[test]
    fn a_missing_token_file_is_created_private_and_read_back() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("token");
        let (t, created) = load_or_create(&path).unwrap();
        assert!(created);
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(load_or_create(&path).unwrap(), (t.clone(), false));
        assert_eq!(read_token_file(&path).unwrap(), t);
        std::fs::write(&path, "abc\n").unwrap();
        let e = load_or_create(&path).unwrap_err().to_string();
        assert!(e.contains("token") && e.contains("3 characters"), "{e}");
    }
}
