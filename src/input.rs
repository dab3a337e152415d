//! Every input file is opened here: it must be a regular file (a FIFO would block forever, a
//! device such as `/dev/zero` never ends), and a file read whole must fit the limit of its kind,
//! checked against its size before a byte is read, so a hostile input costs an error, not
//! gigabytes of memory.

use std::fs::File;
use std::io::Read;
use std::path::Path;

use crate::error::{Error, Result};

/// The largest scan file read (`.bin`, `.label`): a 128-beam sensor's sweep is about 10 MB.
pub const MAX_SCAN_BYTES: u64 = 256 << 20;
/// The largest text file read whole (calibration, poses, times, sidecars, loss logs).
pub const MAX_TEXT_BYTES: u64 = 256 << 20;
/// The largest model file read whole (weights).
pub const MAX_MODEL_BYTES: u64 = 4 << 30;

/// Opens `path` for reading after checking that it is a regular file (symbolic links are
/// followed). Returns the file and its size.
pub fn open(path: &Path) -> Result<(File, u64)> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::format(
            path,
            format!("is {}, not a regular file", kind_of(&meta)),
        ));
    }
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    Ok((file, meta.len()))
}

/// Reads a regular file of at most `limit` bytes whole; `what` names its kind in the error.
pub fn read(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>> {
    let (file, len) = open(path)?;
    if len > limit {
        return Err(Error::format(
            path,
            format!("{len} bytes is more than any {what} this tool reads ({limit} bytes)"),
        ));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    // `take` bounds the read even if the file grows while it is read.
    file.take(limit)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    Ok(bytes)
}

/// sha256 of `bytes`, as lower-case hex (model weights, an input's summary).
pub fn hex_sha256(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// [`read`] as UTF-8 text.
pub fn read_text(path: &Path, what: &str) -> Result<String> {
    let bytes = read(path, MAX_TEXT_BYTES, what)?;
    String::from_utf8(bytes).map_err(|e| Error::format(path, format!("not UTF-8 text: {e}")))
}

fn kind_of(meta: &std::fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = meta.file_type();
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_devices_fifos_directories_and_oversized_files() {
        let e = read(Path::new("/dev/zero"), 10, "scan")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/dev/zero") && e.contains("character device"),
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let e = open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        let fifo = dir.path().join("fifo");
        assert!(
            std::process::Command::new("mkfifo")
                .arg(&fifo)
                .status()
                .unwrap()
                .success()
        );
        let e = open(&fifo).unwrap_err().to_string();
        assert!(e.contains("a FIFO"), "{e}");
        let big = dir.path().join("big.bin");
        std::fs::write(&big, vec![0u8; 100]).unwrap();
        let e = read(&big, 64, "scan").unwrap_err().to_string();
        assert!(e.contains("100 bytes") && e.contains("scan"), "{e}");
        assert_eq!(read(&big, 100, "scan").unwrap().len(), 100);
    }
}
