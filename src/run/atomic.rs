//! run › atomic: every file of a run is written through a temporary file beside it and a
//! rename, so a crash never leaves a half-written file in place of the last good one.

use std::fs;
use std::io::Write as _;
use std::path::Path;

use crate::error::WriteError;

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename. The
/// temporary file is created exclusively under an unpredictable name (`tempfile`, from OS
/// randomness: no result depends on it), so a planted file or link is never followed. The file
/// gets mode 0666 as masked by the process's umask, as other tools' files do (0644 under the
/// usual umask 022: readable by other local users).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    persist_atomic(path, |file| file.write_all(bytes))
}

/// Like [`write_atomic`], with the bytes written by `fill` straight into the temporary file
/// (through a buffer), so a large file is never held whole in memory.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn std::io::Write) -> std::io::Result<()>,
) -> Result<(), WriteError> {
    persist_atomic(path, |file| {
        let mut out = std::io::BufWriter::with_capacity(1 << 20, file);
        fill(&mut out)?;
        out.flush()
    })
}

/// A temporary file `.<name>.<random>.tmp` in `dir` (the pattern `clean_leftovers` removes),
/// created exclusively, with mode 0666 masked by the umask (tempfile's own default is 0600).
pub(crate) fn temporary_file(dir: &Path, name: &str) -> std::io::Result<tempfile::NamedTempFile> {
    let prefix = format!(".{name}.");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        builder.permissions(fs::Permissions::from_mode(0o666));
    }
    builder.tempfile_in(dir)
}

/// A temporary folder `.<name>.<random>.tmp` in `parent`, mode 0777 masked by the umask.
pub(crate) fn temporary_dir(parent: &Path, name: &str) -> std::io::Result<tempfile::TempDir> {
    let prefix = format!(".{name}.");
    tempfile::Builder::new()
        .prefix(&prefix)
        .suffix(".tmp")
        .tempdir_in(parent)
}

/// The mechanism of [`write_atomic`] and [`write_atomic_with`]: a temporary file created
/// exclusively beside `path` (its folder created if missing), filled by `fill`, synced, then
/// renamed over `path`.
fn persist_atomic(
    path: &Path,
    fill: impl FnOnce(&mut fs::File) -> std::io::Result<()>,
) -> Result<(), WriteError> {
    let err = |source| WriteError {
        path: path.display().to_string(),
        source,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(err)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let mut tmp = temporary_file(dir, &name).map_err(err)?;
    fill(tmp.as_file_mut()).map_err(err)?;
    tmp.as_file().sync_all().map_err(err)?;
    tmp.persist(path).map_err(|e| err(e.error))?;
    Ok(())
}
