//! The gateway's token file: a gateway started with no token makes one (128 bits from the
//! operating system's random source) and writes it where only its user can read it; the
//! prosthetist's tools (`myohand --gateway`) find it there, so that nobody types a token on
//! the gateway's own machine, and no other user, web page or program without the user's
//! files can use the gateway.
//!
//! - The directory: `$MYOHAND_STATE_DIR`, else `$XDG_RUNTIME_DIR/myohand` (a per-user tmpfs on
//!   a desktop), else `$HOME/.local/state/myohand`; created with mode 0700.
//! - The file: `gateway-PORT.token` for the gateway's 309-3 TCP port, mode 0600, written
//!   whole (a temporary file renamed over it), so a reader never sees half a token.
//! - Each start replaces it; the token holds while that gateway runs.

use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt, PermissionsExt};
use std::path::PathBuf;

/// Why the token file could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum TokenFileError {
    #[error("no place for the gateway's token: set MYOHAND_STATE_DIR, XDG_RUNTIME_DIR or HOME")]
    NoDirectory,
    #[error("the operating system's random source failed: {0}")]
    Random(String),
    #[error("cannot write the token file {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("{path} can be read by other users (mode {mode:o}): not used; remove it or make it 0600")]
    Exposed { path: PathBuf, mode: u32 },
}

/// The directory of the token files.
pub fn dir() -> Option<PathBuf> {
    let var = |n: &str| std::env::var_os(n).filter(|v| !v.is_empty()).map(PathBuf::from);
    var("MYOHAND_STATE_DIR")
        .or_else(|| var("XDG_RUNTIME_DIR").map(|d| d.join("myohand")))
        .or_else(|| var("HOME").map(|h| h.join(".local/state/myohand")))
}

/// The token file of the gateway whose 309-3 TCP port is `port`.
pub fn path(port: u16) -> Option<PathBuf> {
    dir().map(|d| d.join(format!("gateway-{port}.token")))
}

/// A new random token (32 hex digits: 128 bits).
pub fn new_token() -> Result<String, TokenFileError> {
    let mut b = [0u8; 16];
    getrandom::fill(&mut b).map_err(|e| TokenFileError::Random(e.to_string()))?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// Makes a new token for the gateway on `port` and writes it, replacing the last one: the
/// token and where it is.
pub fn create(port: u16) -> Result<(String, PathBuf), TokenFileError> {
    let path = path(port).ok_or(TokenFileError::NoDirectory)?;
    let token = new_token()?;
    let dir = path.parent().expect("a file in a directory");
    let err = |source| TokenFileError::Write { path: path.clone(), source };
    std::fs::DirBuilder::new().recursive(true).mode(0o700).create(dir).map_err(err)?;
    // A directory that existed keeps its mode; the file's own mode is what protects it.
    let tmp = dir.join(format!(".gateway-{port}.token.{}", std::process::id()));
    let written = (|| {
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(&tmp)?;
        f.write_all(token.as_bytes())?;
        f.write_all(b"\n")?;
        f.sync_all()?;
        std::fs::rename(&tmp, &path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(e));
    }
    Ok((token, path))
}

/// The token of the gateway on `port`, if its file is there (none if it is not, or cannot be
/// read); an error if others could read it.
pub fn read(port: u16) -> Result<Option<String>, TokenFileError> {
    let Some(path) = path(port) else { return Ok(None) };
    let Ok(meta) = std::fs::metadata(&path) else { return Ok(None) };
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(TokenFileError::Exposed { path, mode });
    }
    Ok(std::fs::read_to_string(&path).ok().and_then(|t| t.lines().next().map(str::to_string)).filter(|t| !t.is_empty()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The environment is the process's: these run in one test, one after the other.
    #[test]
    fn a_token_is_written_for_its_owner_only_replaced_at_each_start_and_found_again() {
        let d = tempfile::tempdir().unwrap();
        let state = d.path().join("state");
        std::env::set_var("MYOHAND_STATE_DIR", &state);
        assert_eq!(read(60000).unwrap(), None, "none yet");
        let (a, p) = create(60000).unwrap();
        assert_eq!(p, state.join("gateway-60000.token"));
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
        assert_eq!(std::fs::metadata(&p).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(std::fs::metadata(&state).unwrap().permissions().mode() & 0o777, 0o700);
        assert_eq!(read(60000).unwrap().as_deref(), Some(a.as_str()));
        assert_eq!(read(60001).unwrap(), None, "another port, another gateway");
        let (b, _) = create(60000).unwrap();
        assert_ne!(a, b, "the next start replaces it");
        assert_eq!(read(60000).unwrap().as_deref(), Some(b.as_str()));
        assert_eq!(std::fs::read_dir(&state).unwrap().count(), 1, "no temporary file left");
        // A file others can read is not trusted.
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(matches!(read(60000), Err(TokenFileError::Exposed { mode: 0o644, .. })));
        std::env::remove_var("MYOHAND_STATE_DIR");
    }
}
