//! Summary records that an MCAP writer gathers while it writes (each chunk's index record,
//! each channel record) and writes only at the end, kept out of memory.
//!
//! A chunk index record holds 10 bytes per channel of its chunk, and a long-running
//! estimator closes chunks every second with thousands of channels in each: in memory,
//! that summary grew by tens of MiB an hour until the file rotated. In a file of its own
//! it costs nothing but disk. The file is unlinked as soon as it is opened, so it vanishes
//! with the process whatever ends it; a log whose summary was never written is rebuilt by
//! `shoal log recover` from the chunks themselves.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::Path;

/// Bytes appended in order, read back once.
pub(crate) struct Spool {
    inner: Inner,
    len: u64,
}

enum Inner {
    /// For writers on anything but a file (tests, in-memory logs).
    Memory(Vec<u8>),
    File(BufWriter<File>),
}

impl Spool {
    pub(crate) fn memory() -> Self {
        Self {
            inner: Inner::Memory(Vec::new()),
            len: 0,
        }
    }

    /// An unlinked file beside `log` (named after it while it exists).
    pub(crate) fn beside(log: &Path, kind: &str) -> std::io::Result<Self> {
        let name = log
            .file_name()
            .map_or_else(|| "log".into(), |n| n.to_string_lossy().into_owned());
        let path = log.with_file_name(format!(".{name}.{kind}.spool"));
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)?;
        // Open descriptors keep an unlinked file alive (POSIX); elsewhere it stays behind
        // as a hidden file, overwritten by the next log of the same name.
        let _ = std::fs::remove_file(&path);
        Ok(Self {
            inner: Inner::File(BufWriter::with_capacity(1 << 16, file)),
            len: 0,
        })
    }

    pub(crate) fn append(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        match &mut self.inner {
            Inner::Memory(v) => v.extend_from_slice(bytes),
            Inner::File(w) => w.write_all(bytes)?,
        }
        self.len += bytes.len() as u64;
        Ok(())
    }

    /// Bytes appended so far.
    pub(crate) fn len(&self) -> u64 {
        self.len
    }

    /// Hands every byte appended so far to `sink`, in order, in blocks.
    pub(crate) fn replay(
        &mut self,
        mut sink: impl FnMut(&[u8]) -> std::io::Result<()>,
    ) -> std::io::Result<()> {
        match &mut self.inner {
            Inner::Memory(v) => sink(v),
            Inner::File(w) => {
                w.flush()?;
                let file = w.get_mut();
                file.seek(SeekFrom::Start(0))?;
                let mut block = vec![0u8; 1 << 16];
                let mut left = self.len;
                while left > 0 {
                    let n = block.len().min(usize::try_from(left).unwrap_or(usize::MAX));
                    file.read_exact(&mut block[..n])?;
                    sink(&block[..n])?;
                    left -= n as u64;
                }
                // Appending again goes to the end.
                file.seek(SeekFrom::End(0))?;
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read_back(spool: &mut Spool) -> Vec<u8> {
        let mut out = Vec::new();
        spool
            .replay(|b| {
                out.extend_from_slice(b);
                Ok(())
            })
            .unwrap();
        out
    }

    #[test]
    fn a_file_spool_reads_back_what_was_appended_and_leaves_no_file() {
        let dir = std::env::temp_dir().join(format!("shoal-spool-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("fleet.mcap");
        let mut file = Spool::beside(&log, "chunk-index").unwrap();
        let mut memory = Spool::memory();
        // More than one block, in pieces of odd sizes.
        let mut expected = Vec::new();
        for i in 0..20_000u32 {
            let piece: Vec<u8> = (0..(i % 13)).map(|j| (i + j) as u8).collect();
            file.append(&piece).unwrap();
            memory.append(&piece).unwrap();
            expected.extend_from_slice(&piece);
        }
        assert_eq!(file.len(), expected.len() as u64);
        assert_eq!(read_back(&mut file), expected);
        assert_eq!(read_back(&mut memory), expected);
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
        assert!(left.is_empty(), "{left:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
