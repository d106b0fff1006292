//! Writing and reading back the files a run leaves, so that neither a crash nor a damaged disk
//! passes for state (docs/faults.md, "Storage faults").
//!
//! Every file is written under a temporary name beside its own, flushed to the disk (fsync),
//! then renamed over it and its folder flushed: a crash or a full disk mid-write leaves the
//! previous file whole. A checked file also ends with the SHA-256 of everything before it,
//! verified when read: a flipped bit, a truncated or a torn file is refused, never decoded into
//! another state. SHA-256 rather than a CRC: it is already at hand (`ring`, the transport
//! security's), costs microseconds for a checkpoint, and no damage of any length or pattern
//! passes it, where a 32-bit CRC lets one pattern in four billion through.

use std::io::Write;
use std::path::{Path, PathBuf};

use ring::digest::{digest, SHA256, SHA256_OUTPUT_LEN};

/// Writes `content`, then its SHA-256, to `path` atomically ([`write_atomically`]).
pub fn write_checked(path: &Path, content: &[u8]) -> std::io::Result<()> {
    let mut bytes = Vec::with_capacity(content.len() + SHA256_OUTPUT_LEN);
    bytes.extend_from_slice(content);
    bytes.extend_from_slice(digest(&SHA256, content).as_ref());
    write_atomically(path, &bytes)
}

/// Why a checked file is refused.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error(
        "its checksum does not match its content ({0} bytes): the file is damaged, truncated or \
         was torn while written, and is refused"
    )]
    Damaged(usize),
}

/// Reads a file [`write_checked`] wrote: its content, once its checksum matches.
pub fn read_checked(path: &Path) -> Result<Vec<u8>, ReadError> {
    let mut bytes = std::fs::read(path)?;
    let Some(end) = bytes.len().checked_sub(SHA256_OUTPUT_LEN) else {
        return Err(ReadError::Damaged(bytes.len()));
    };
    if digest(&SHA256, &bytes[..end]).as_ref() != &bytes[end..] {
        return Err(ReadError::Damaged(bytes.len()));
    }
    bytes.truncate(end);
    Ok(bytes)
}

/// The temporary name `path` is written under before it is renamed.
pub fn temporary_of(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Writes `bytes` to a temporary file beside `path`, flushes it to the disk, renames it over
/// `path` and flushes the folder, so that `path` is the previous file or the new one, whole.
/// A failed write removes the temporary file (a full disk is left as full as it was).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temporary_of(path);
    let written = std::fs::File::create(&tmp)
        .and_then(|mut file| file.write_all(bytes).and_then(|()| file.sync_all()))
        .and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written?;
    let folder = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    // A folder opened read-only can be flushed on Linux; where it cannot, the rename is still
    // atomic, only perhaps not yet on the disk.
    if let Ok(dir) = std::fs::File::open(folder) {
        let _ = dir.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checked_file_reads_back_and_any_flipped_bit_or_cut_is_refused() {
        let dir = tempfile_dir();
        let path = dir.join("f.bin");
        let content: Vec<u8> = (0..200u8).collect();
        write_checked(&path, &content).unwrap();
        assert_eq!(read_checked(&path).unwrap(), content);
        assert!(!temporary_of(&path).exists());
        let whole = std::fs::read(&path).unwrap();
        for bit in 0..whole.len() * 8 {
            let mut damaged = whole.clone();
            damaged[bit / 8] ^= 1 << (bit % 8);
            std::fs::write(&path, &damaged).unwrap();
            assert!(matches!(read_checked(&path), Err(ReadError::Damaged(_))));
        }
        for len in 0..whole.len() {
            std::fs::write(&path, &whole[..len]).unwrap();
            assert!(matches!(read_checked(&path), Err(ReadError::Damaged(_))));
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_failed_write_leaves_the_previous_file_whole() {
        let dir = tempfile_dir();
        let path = dir.join("f.bin");
        write_checked(&path, b"first").unwrap();
        // A folder where the temporary file should be makes its creation fail.
        std::fs::create_dir(temporary_of(&path)).unwrap();
        assert!(write_checked(&path, b"second").is_err());
        assert_eq!(read_checked(&path).unwrap(), b"first");
        std::fs::remove_dir_all(dir).unwrap();
    }

    fn tempfile_dir() -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "skidsim-durable-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }
}
