//! Recovery of an MCAP file whose writer did not finish (killed, power lost): every message
//! up to the first damaged or cut-off record, every metadata record, rewritten as a complete
//! file with chunk indexes and a summary, so that indexed readers (Python `mcap`, Foxglove)
//! open it. Written with the `mcap` crate's writer: recovery copies any file's channels and
//! schemas as they are, not only Shoal's.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use crate::mcap_read::{MAGIC, ReadError};

/// Why a file could not be recovered.
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    /// The input could not be read, or is no MCAP file.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The output could not be written.
    #[error("cannot write {path}: {message}")]
    Write {
        /// The output.
        path: String,
        /// Why.
        message: String,
    },
    /// The output would replace the input.
    #[error("the output {0} is the input: write the recovered file elsewhere")]
    SameFile(String),
}

/// What a recovery found and wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecoverReport {
    /// Messages copied.
    pub messages: u64,
    /// Metadata records copied.
    pub metadata: u64,
    /// Whether the input was already complete (it had its footer).
    pub was_complete: bool,
    /// Where the input's readable part ended, when it did not end cleanly.
    pub damage: Option<String>,
}

/// Rewrites `input` (finished or not) as a complete MCAP file at `output`.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, RecoverError> {
    let in_name = input.display().to_string();
    let out_name = output.display().to_string();
    if input
        .canonicalize()
        .ok()
        .is_some_and(|i| output.canonicalize().ok() == Some(i))
    {
        return Err(RecoverError::SameFile(out_name));
    }
    let bytes = std::fs::read(input).map_err(|source| ReadError::Io {
        path: in_name.clone(),
        source,
    })?;
    if !bytes.starts_with(MAGIC) {
        return Err(ReadError::NotMcap { path: in_name }.into());
    }
    let write_err = |e: mcap::McapError| RecoverError::Write {
        path: out_name.clone(),
        message: e.to_string(),
    };
    let mut report = RecoverReport {
        was_complete: bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC),
        ..RecoverReport::default()
    };
    let options = mcap::read::Options::IgnoreEndMagic.into();

    // Header profile and metadata records, in file order (chunks skipped over).
    let mut profile = String::new();
    let mut metadata = Vec::new();
    if let Ok(reader) = mcap::read::LinearReader::new_with_options(&bytes, options) {
        for record in reader {
            match record {
                Ok(mcap::records::Record::Header(h)) => profile = h.profile,
                Ok(mcap::records::Record::Metadata(m)) => metadata.push(m),
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    let file = File::create(output).map_err(|e| RecoverError::Write {
        path: out_name.clone(),
        message: e.to_string(),
    })?;
    let mut writer = mcap::WriteOptions::new()
        .profile(profile)
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))
        .map_err(write_err)?;
    for m in &metadata {
        writer.write_metadata(m).map_err(write_err)?;
        report.metadata += 1;
    }
    match mcap::MessageStream::new_with_options(&bytes, options) {
        Ok(stream) => {
            for message in stream {
                match message {
                    Ok(m) => {
                        writer.write(&m).map_err(write_err)?;
                        report.messages += 1;
                    }
                    Err(e) => {
                        report.damage = Some(format!(
                            "damaged or cut-off record after {} messages: {e}",
                            report.messages
                        ));
                        break;
                    }
                }
            }
        }
        Err(e) => report.damage = Some(format!("unreadable after the header: {e}")),
    }
    if report.damage.is_none() && !report.was_complete {
        report.damage = Some("no footer: the writer did not finish".into());
    }
    writer.finish().map_err(write_err)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Imu, LogOptions, McapLog, MsgHeader, read_log};

    fn temp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("shoal-recover-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_cut_off_file_is_rewritten_complete_up_to_its_last_whole_chunk() {
        let dir = temp("cut");
        let path = dir.join("crashed.mcap");
        let options = LogOptions {
            chunk_size_bytes: 4096,
            zstd_level: 1,
        };
        let mut log = McapLog::create(&path, options).unwrap();
        log.write_metadata("shoal.config", [("k".to_string(), "v".to_string())].into())
            .unwrap();
        for i in 0..2000u64 {
            let imu = Imu {
                header: MsgHeader::new(i * 20_000_000, i as u32),
                ..Imu::default()
            };
            log.write(
                "shoal/f/vehicles/a/telemetry/imu",
                i * 20_000_000,
                i * 20_000_000,
                &imu,
            )
            .unwrap();
        }
        log.flush().unwrap();
        drop(log);
        // The writer dies in the middle of a record: cut the file there.
        let bytes = std::fs::read(&path).unwrap();
        let cut = bytes.len() - 37;
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let out = dir.join("recovered.mcap");
        let report = recover(&path, &out).unwrap();
        assert!(!report.was_complete);
        assert!(report.damage.is_some());
        assert_eq!(report.metadata, 1);
        assert!(report.messages > 1000, "{report:?}");
        // Complete and indexed, with every recovered message.
        let out_bytes = std::fs::read(&out).unwrap();
        let summary = mcap::Summary::read(&out_bytes).unwrap().expect("a summary");
        assert!(!summary.chunk_indexes.is_empty());
        let read = read_log(&out, |_| {}).unwrap();
        assert!(read.truncated.is_none(), "{read:?}");
        assert_eq!(read.records, report.messages);
        assert!(read.metadata.contains_key("shoal.config"));
        assert!(matches!(
            recover(&out, &out),
            Err(RecoverError::SameFile(_))
        ));
        assert!(matches!(
            recover(&dir.join("missing.mcap"), &dir.join("x.mcap")),
            Err(RecoverError::Read(ReadError::Io { .. }))
        ));
    }
}
