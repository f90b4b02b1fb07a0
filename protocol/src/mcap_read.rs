//! Reading Shoal MCAP logs back (feature `mcap`): the one reader used by `shoal identify`,
//! `shoal train`, `shoal analyze` and `shoal replay`.
//!
//! A log is read in file order, message by message, and every message on a Shoal key is
//! decoded into a typed [`LogEntry`]. Nothing is fatal past the file header:
//!
//! - a file cut short (a crashed run) is read up to the last complete chunk and
//!   [`LogSummary::truncated`] says why reading stopped;
//! - messages on topics that are not Shoal keys are counted in
//!   [`LogSummary::foreign_messages`], payloads that do not decode in
//!   [`LogSummary::undecodable`]; neither stops the read.
//!
//! Only "not an MCAP file at all" ([`ReadError::NotMcap`]) and I/O errors are errors.

use std::collections::BTreeMap;
use std::path::Path;

use crate::codec::{DecodeError, decode};
use crate::keys::{self, EstimatorStream, Id, ParsedKey, VehicleStream};
use crate::messages::{
    Coefficients, Estimate, EstimatorStatistics, GroundTruth, Innovation, ReferencePath,
    VehicleStatistics,
};
use crate::telemetry::Telemetry;

pub(crate) use crate::mcap_scan::MCAP_MAGIC as MAGIC;

/// Why a log could not be read at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic bytes.
    #[error("{path} is not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap {
        /// The path.
        path: String,
    },
}

/// One decoded message of a log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRecord {
    /// MCAP log time: when the message was received (simulation: its arrival time).
    pub log_time_ns: u64,
    /// MCAP publish time: the measurement stamp.
    pub publish_time_ns: u64,
    /// The fleet of the key.
    pub fleet: Id,
    /// What the message is.
    pub entry: LogEntry,
}

/// A decoded message by what its key says it is.
// Estimates (two 6x6 covariances) dwarf the other variants, but records are handed over one
// at a time and most of a log's records are estimates or telemetry: boxing would only add
// an allocation per estimate.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum LogEntry {
    /// Telemetry of one vehicle.
    Telemetry {
        /// The vehicle.
        vehicle: Id,
        /// The message.
        telemetry: Telemetry,
    },
    /// Simulator ground truth.
    Truth {
        /// The vehicle.
        vehicle: Id,
        /// The message.
        truth: GroundTruth,
    },
    /// The reference path a vehicle follows.
    Reference {
        /// The vehicle.
        vehicle: Id,
        /// The message.
        path: ReferencePath,
    },
    /// One model's estimate.
    Estimate {
        /// The vehicle.
        vehicle: Id,
        /// The model id (`kinematic`, `dynamic`, ...).
        model: Id,
        /// The message.
        estimate: Estimate,
    },
    /// One model's measurement update (innovation, its covariance, the gate verdict).
    Innovation {
        /// The vehicle.
        vehicle: Id,
        /// The model id (`kinematic`, `dynamic`, ...).
        model: Id,
        /// The message.
        innovation: Innovation,
    },
    /// Identified coefficients.
    Coefficients {
        /// The vehicle.
        vehicle: Id,
        /// The message.
        coefficients: Coefficients,
    },
    /// Per-vehicle estimator statistics.
    VehicleStats {
        /// The vehicle.
        vehicle: Id,
        /// The message.
        stats: VehicleStatistics,
    },
    /// Estimator-instance statistics.
    EstimatorStats {
        /// The instance.
        instance: Id,
        /// The message.
        stats: EstimatorStatistics,
    },
}

impl LogEntry {
    /// The vehicle this entry belongs to, if any.
    pub fn vehicle(&self) -> Option<&Id> {
        match self {
            Self::Telemetry { vehicle, .. }
            | Self::Truth { vehicle, .. }
            | Self::Reference { vehicle, .. }
            | Self::Estimate { vehicle, .. }
            | Self::Innovation { vehicle, .. }
            | Self::Coefficients { vehicle, .. }
            | Self::VehicleStats { vehicle, .. } => Some(vehicle),
            Self::EstimatorStats { .. } => None,
        }
    }
}

/// What a read saw besides the decoded records.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogSummary {
    /// Shoal messages decoded and handed to the caller.
    pub records: u64,
    /// Messages on topics that are not Shoal data keys (other tools' channels).
    pub foreign_messages: u64,
    /// Messages on Shoal keys whose payload did not decode, by topic.
    pub undecodable: BTreeMap<String, u64>,
    /// `Some(reason)` when the file ended early (no footer, or a damaged record): everything
    /// before the damage was read.
    pub truncated: Option<String>,
    /// Metadata records by name (e.g. `shoal.config`), read from the data section.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The MCAP profile in the header (`ros2` for Shoal logs).
    pub profile: String,
}

/// A whole log in memory: its records in file order and the summary of the read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunLog {
    /// Decoded records in file order (log-time order for Shoal's writers).
    pub records: Vec<LogRecord>,
    /// What else the read saw.
    pub summary: LogSummary,
}

impl RunLog {
    /// Reads the whole file at `path`.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, ReadError> {
        let mut records = Vec::new();
        let summary = read_log(path, |r| records.push(r))?;
        Ok(Self { records, summary })
    }

    /// The vehicle ids that appear in the log, sorted.
    pub fn vehicles(&self) -> Vec<Id> {
        let mut ids: Vec<Id> = self
            .records
            .iter()
            .filter_map(|r| r.entry.vehicle().cloned())
            .collect();
        ids.sort_by(|a, b| a.as_str().cmp(b.as_str()));
        ids.dedup();
        ids
    }
}

/// Reads the log at `path`, calling `on_record` for each decoded Shoal message in file
/// order. Returns what else was seen (truncation, foreign and undecodable messages, metadata).
pub fn read_log(
    path: impl AsRef<Path>,
    on_record: impl FnMut(LogRecord),
) -> Result<LogSummary, ReadError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.display().to_string(),
        source,
    })?;
    read_log_bytes(&bytes, on_record).map_err(|()| ReadError::NotMcap {
        path: path.display().to_string(),
    })
}

/// [`read_log`] on bytes in memory; `Err(())` when they are not MCAP.
// The only failure is "not MCAP", which `read_log` turns into a `ReadError` with the path.
#[allow(clippy::result_unit_err)]
pub fn read_log_bytes(
    bytes: &[u8],
    mut on_record: impl FnMut(LogRecord),
) -> Result<LogSummary, ()> {
    if !bytes.starts_with(MAGIC) {
        return Err(());
    }
    let mut summary = LogSummary::default();
    let complete = bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC);
    // Always lenient about the end: a complete file reads the same either way.
    let options = mcap::read::Options::IgnoreEndMagic.into();

    // Pass 1: header profile and metadata records (whole records, chunks skipped over).
    if let Ok(reader) = mcap::read::LinearReader::new_with_options(bytes, options) {
        for record in reader {
            match record {
                Ok(mcap::records::Record::Header(h)) => summary.profile = h.profile,
                Ok(mcap::records::Record::Metadata(m)) => {
                    summary.metadata.insert(m.name, m.metadata);
                }
                Ok(_) => {}
                Err(_) => break, // reported by pass 2
            }
        }
    }

    // Pass 2: messages.
    let stream = match mcap::MessageStream::new_with_options(bytes, options) {
        Ok(s) => s,
        Err(e) => {
            summary.truncated = Some(format!("unreadable after the header: {e}"));
            return Ok(summary);
        }
    };
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                summary.truncated = Some(format!(
                    "damaged or cut-off record after {} messages: {e}",
                    summary.records
                ));
                break;
            }
        };
        let topic = message.channel.topic.as_str();
        match decode_entry(topic, &message.data) {
            Ok(Some((fleet, entry))) => {
                summary.records += 1;
                on_record(LogRecord {
                    log_time_ns: message.log_time,
                    publish_time_ns: message.publish_time,
                    fleet,
                    entry,
                });
            }
            Ok(None) => summary.foreign_messages += 1,
            Err(_) => *summary.undecodable.entry(topic.to_owned()).or_default() += 1,
        }
    }
    if summary.truncated.is_none() && !complete {
        summary.truncated = Some(format!(
            "the file has no footer (the writer did not finish); read {} messages up to the last complete chunk",
            summary.records
        ));
    }
    Ok(summary)
}

/// Decodes one payload by its key. `Ok(None)`: not a Shoal data key (or one that carries no
/// logged data, such as the liveliness token).
pub fn decode_entry(topic: &str, payload: &[u8]) -> Result<Option<(Id, LogEntry)>, DecodeError> {
    let Ok(parsed) = keys::parse(topic) else {
        return Ok(None);
    };
    let id = |s: &str| Id::new(s).expect("parse validated the id");
    let (fleet, entry) = match parsed {
        ParsedKey::Vehicle {
            fleet,
            vehicle,
            stream,
        } => {
            let vehicle = id(vehicle);
            let entry = match stream {
                VehicleStream::Telemetry(kind) => LogEntry::Telemetry {
                    vehicle,
                    telemetry: Telemetry::decode(kind, payload)?,
                },
                VehicleStream::Truth => LogEntry::Truth {
                    vehicle,
                    truth: decode(payload)?,
                },
                VehicleStream::Reference => LogEntry::Reference {
                    vehicle,
                    path: decode(payload)?,
                },
                VehicleStream::Estimate { model } => LogEntry::Estimate {
                    vehicle,
                    model: id(model),
                    estimate: decode(payload)?,
                },
                VehicleStream::Innovation { model } => LogEntry::Innovation {
                    vehicle,
                    model: id(model),
                    innovation: decode(payload)?,
                },
                VehicleStream::Coefficients => LogEntry::Coefficients {
                    vehicle,
                    coefficients: decode(payload)?,
                },
                VehicleStream::Stats => LogEntry::VehicleStats {
                    vehicle,
                    stats: decode(payload)?,
                },
                VehicleStream::State => return Ok(None),
            };
            (fleet, entry)
        }
        ParsedKey::Estimator {
            fleet,
            instance,
            stream,
        } => match stream {
            EstimatorStream::Stats => (
                fleet,
                LogEntry::EstimatorStats {
                    instance: id(instance),
                    stats: decode(payload)?,
                },
            ),
            EstimatorStream::Alive => return Ok(None),
        },
    };
    Ok(Some((id(fleet), entry)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mcap_log::{LogOptions, McapLog};
    use crate::messages::{Imu, MsgHeader};

    fn sample_log(finish: bool, flush_every: usize) -> Vec<u8> {
        let mut bytes = std::io::Cursor::new(Vec::new());
        {
            let mut log = McapLog::new(
                &mut bytes,
                LogOptions {
                    chunk_size_bytes: 1 << 20,
                    zstd_level: 3,
                },
            )
            .unwrap();
            log.write_metadata(
                "shoal.config",
                BTreeMap::from([("seed".into(), "7".into())]),
            )
            .unwrap();
            for i in 0..100u64 {
                let imu = Imu {
                    header: MsgHeader::new(i * 20_000_000, i as u32),
                    ..Default::default()
                };
                log.write("shoal/f/vehicles/a/telemetry/imu", i + 1, i, &imu)
                    .unwrap();
                if (i as usize + 1).is_multiple_of(flush_every) {
                    log.flush().unwrap();
                }
            }
            log.write_payload(
                "shoal/f/vehicles/a/telemetry/depth",
                "shoal_msgs/Depth",
                500,
                500,
                &[1, 2, 3],
            )
            .unwrap();
            log.write_payload("/rosout", "shoal_msgs/Depth", 501, 501, &[0; 8])
                .unwrap();
            let innovation = crate::messages::Innovation {
                header: MsgHeader::new(490, 0),
                model: "dynamic".into(),
                kind: crate::messages::InnovationKind::Depth.to_wire(),
                innovation: vec![0.1],
                innovation_covariance: vec![0.04],
                nis: 0.25,
                gated: false,
            };
            if finish {
                // Only in the complete log: the truncation test counts the IMU messages.
                log.write(
                    "shoal/f/vehicles/a/innovation/dynamic",
                    502,
                    490,
                    &innovation,
                )
                .unwrap();
            }
            if finish {
                log.finish().unwrap();
            } else {
                // As after `kill -9`: nothing after the last flush reaches the file.
                log.flush().unwrap();
                std::mem::forget(log);
            }
        }
        bytes.into_inner()
    }

    #[test]
    fn reads_complete_log_with_metadata_and_counts_the_rest() {
        let bytes = sample_log(true, 1000);
        let mut seen = Vec::new();
        let summary = read_log_bytes(&bytes, |r| seen.push(r)).unwrap();
        assert_eq!(summary.truncated, None);
        assert_eq!(summary.records, 101);
        assert_eq!(seen.len(), 101);
        match &seen[100].entry {
            LogEntry::Innovation {
                vehicle,
                model,
                innovation,
            } => {
                assert_eq!((vehicle.as_str(), model.as_str()), ("a", "dynamic"));
                assert_eq!(innovation.nis, 0.25);
            }
            other => panic!("unexpected {other:?}"),
        }
        assert_eq!(summary.foreign_messages, 1);
        assert_eq!(
            summary
                .undecodable
                .get("shoal/f/vehicles/a/telemetry/depth"),
            Some(&1)
        );
        assert_eq!(summary.metadata["shoal.config"]["seed"], "7");
        assert_eq!(summary.profile, "ros2");
        assert_eq!(seen[3].log_time_ns, 4);
        assert_eq!(seen[3].publish_time_ns, 3);
        match &seen[3].entry {
            LogEntry::Telemetry {
                vehicle,
                telemetry: Telemetry::Imu(imu),
            } => {
                assert_eq!(vehicle.as_str(), "a");
                assert_eq!(imu.header.seq, 3);
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn truncated_log_reads_up_to_the_last_flushed_chunk() {
        let full = sample_log(false, 10);
        // Unfinished file: all 100 flushed messages, flagged as truncated.
        let summary = read_log_bytes(&full, |_| {}).unwrap();
        assert_eq!(summary.records, 100);
        assert!(summary.truncated.is_some());
        // Cut in the middle: a prefix of the messages, in order, never a panic.
        let mut last = 0;
        for cut in (9..full.len()).step_by(97) {
            let mut n = 0u64;
            let summary = read_log_bytes(&full[..cut], |r| {
                assert_eq!(r.publish_time_ns, n);
                n += 1;
            })
            .unwrap();
            assert!(summary.truncated.is_some(), "cut at {cut}");
            assert!(
                summary.records >= last,
                "more bytes never read fewer messages"
            );
            last = summary.records;
        }
        assert!(
            last >= 90,
            "a cut near the end keeps the flushed chunks: {last}"
        );
    }

    #[test]
    fn not_mcap_is_an_error() {
        assert!(read_log_bytes(b"hello world, not mcap", |_| {}).is_err());
        let dir = std::env::temp_dir().join(format!("shoal-read-{}", std::process::id()));
        std::fs::write(&dir, b"PK\x03\x04 zip").unwrap();
        let err = read_log(&dir, |_| {}).unwrap_err();
        assert!(err.to_string().contains("not an MCAP file"), "{err}");
        std::fs::remove_file(&dir).unwrap();
    }
}
