//! The one way every output file is written: into a temporary file in the destination folder,
//! flushed to disk, then renamed over the destination. A failed or interrupted run never leaves
//! a half-written file at the destination, and a destination that exists but is not a regular
//! file (a device node, a FIFO, a folder) is refused rather than replaced by the rename.

use std::fs::File;
use std::path::{Path, PathBuf};

use tempfile::NamedTempFile;

use crate::error::{Error, Result};

/// A file that appears at its destination only when [`commit`](Self::commit) succeeds; dropped
/// uncommitted, its temporary file is removed.
#[derive(Debug)]
pub struct AtomicFile {
    temp: NamedTempFile,
    path: PathBuf,
}

/// Errors when `output` is the same file as one of `inputs` (same device and inode, so links
/// and other spellings of the path count): the rename would replace an input, and a stage that
/// streams its input would read its own output.
pub fn refuse_overwriting_inputs<'a>(
    output: &Path,
    inputs: impl IntoIterator<Item = &'a Path>,
) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let Ok(out) = std::fs::metadata(output) else {
        return Ok(()); // a new file cannot be an input
    };
    for input in inputs {
        if let Ok(meta) = std::fs::metadata(input)
            && (meta.dev(), meta.ino()) == (out.dev(), out.ino())
        {
            return Err(Error::format(
                output,
                format!(
                    "the output is the input {}; refusing to overwrite it",
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

impl AtomicFile {
    /// A temporary file beside `path` (`.NAME.XXXXXX.partial.EXT`). The folder must exist.
    pub fn create(path: &Path) -> Result<Self> {
        if let Ok(meta) = std::fs::metadata(path)
            && !meta.is_file()
        {
            return Err(Error::format(
                path,
                "output exists and is not a regular file; refusing to replace it",
            ));
        }
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !dir.is_dir() {
            return Err(Error::format(&dir, "output folder does not exist"));
        }
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
        // The temporary file keeps the extension: writers such as the PNG encoder choose the
        // format by it.
        let suffix = match path.extension().and_then(|e| e.to_str()) {
            Some(ext) => format!(".partial.{ext}"),
            None => ".partial".to_string(),
        };
        let temp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(&suffix)
            .tempfile_in(&dir)
            .map_err(|e| Error::io(&dir, e))?;
        Ok(Self {
            temp,
            path: path.to_path_buf(),
        })
    }

    /// The temporary file (to write through).
    pub fn file(&self) -> &File {
        self.temp.as_file()
    }

    /// Where the temporary file is now.
    pub fn temp_path(&self) -> &Path {
        self.temp.path()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flushes the temporary file to disk, gives it the usual 0644 (temporary files are created
    /// 0600) and renames it to the destination. Returns its size in bytes.
    pub fn commit(self) -> Result<u64> {
        let file = self.temp.as_file();
        file.sync_all()
            .map_err(|e| Error::io(self.temp.path(), e))?;
        let size = file
            .metadata()
            .map_err(|e| Error::io(self.temp.path(), e))?
            .len();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(self.temp.path(), std::fs::Permissions::from_mode(0o644))
                .map_err(|e| Error::io(self.temp.path(), e))?;
        }
        self.temp
            .persist(&self.path)
            .map_err(|e| Error::io(&self.path, e.error))?;
        Ok(size)
    }
}

/// Creates the destination's folder if needed (training artifacts may go to a new folder).
fn ensure_parent(path: &Path) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    ensure_parent(path)?;
    let out = AtomicFile::create(path)?;
    out.file()
        .write_all(bytes)
        .map_err(|e| Error::io(out.temp_path(), e))?;
    out.commit().map(|_| ())
}

/// Lets `write` produce the file at a temporary path (for writers that take a path, such as
/// the PNG encoder), then commits it to `path`.
pub fn with_temp_file(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    ensure_parent(path)?;
    let out = AtomicFile::create(path)?;
    write(out.temp_path())?;
    out.commit().map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_appears_only_on_commit_and_a_dropped_one_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        let out = AtomicFile::create(&path).unwrap();
        std::io::Write::write_all(&mut out.file(), b"hello").unwrap();
        assert!(!path.exists());
        assert_eq!(out.commit().unwrap(), 5);
        assert_eq!(std::fs::read(&path).unwrap(), b"hello");
        drop(AtomicFile::create(&dir.path().join("b.txt")).unwrap());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_destination_that_is_not_a_regular_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let err = write_file(dir.path(), b"x").unwrap_err().to_string();
        assert!(err.contains("not a regular file"), "{err}");
        #[cfg(unix)]
        {
            let err = write_file(Path::new("/dev/null"), b"x")
                .unwrap_err()
                .to_string();
            assert!(err.contains("not a regular file"), "{err}");
        }
    }
}
