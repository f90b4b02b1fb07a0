//! Writing Shoal messages to MCAP (feature `mcap`).
//!
//! Layout, shared by `shoal sim`, the estimator's logger and replay: one channel per Zenoh
//! key, with the key as topic; each channel's schema is the message's `ros2msg` text
//! ([`crate::schema_text`]) and its message encoding `cdr`, so Foxglove and
//! `mcap-ros2-support` decode every message without Shoal. `log_time` is when the message
//! was received (for a simulation: its arrival time), `publish_time` its measurement stamp.
//! Chunks are zstd-compressed; [`McapLog::flush`] closes the open chunk so that a reader
//! sees everything written so far even if the process dies before [`McapLog::finish`].

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use crate::codec::{EncodeError, Message, encode_into};
use crate::schema::{ros2_type_name, schema_text_for};

/// Options of a new log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogOptions {
    /// Uncompressed bytes per chunk before it is compressed and written.
    pub chunk_size_bytes: u64,
    /// zstd level (1-19). 1: on Shoal's logs level 3 made files 0.2 % smaller for 25 %
    /// more of the writer's CPU (docs/performance.md).
    pub zstd_level: u32,
}

impl Default for LogOptions {
    fn default() -> Self {
        Self {
            chunk_size_bytes: 1 << 20,
            zstd_level: 1,
        }
    }
}

/// Why a log could not be written.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be created.
    #[error("cannot create {path}: {source}")]
    Create {
        /// The path.
        path: String,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer failed (I/O or format).
    #[error("MCAP write failed: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The message could not be encoded.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// A type name that is not one of the protocol's messages.
    #[error("unknown message type {0}")]
    UnknownType(String),
    /// The same topic was used with two message types.
    #[error("topic {topic} carries {existing}, not {requested}")]
    TopicType {
        /// The topic.
        topic: String,
        /// Its type so far.
        existing: String,
        /// The type asked for now.
        requested: String,
    },
}

struct ChannelState {
    id: u16,
    msg_path: &'static str,
    sequence: u32,
}

/// An MCAP file being written.
pub struct McapLog<W: Write + Seek> {
    writer: mcap::Writer<W>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, ChannelState>,
    buf: Vec<u8>,
    messages: u64,
}

impl McapLog<BufWriter<File>> {
    /// Creates (truncates) the file at `path`.
    pub fn create(path: impl AsRef<Path>, options: LogOptions) -> Result<Self, LogError> {
        let path = path.as_ref();
        let file = File::create(path).map_err(|source| LogError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Self::new(BufWriter::with_capacity(1 << 16, file), options)
    }
}

impl<W: Write + Seek> McapLog<W> {
    /// Starts a log on `w`.
    pub fn new(w: W, options: LogOptions) -> Result<Self, LogError> {
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("shoal ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(options.zstd_level)
            // Single-threaded zstd, on the writing thread: `mcap` defaults to one worker
            // per physical CPU, whose per-record hand-offs cost about what the compression
            // they move saves (the same total CPU, measured with `shoal replay`), and a
            // busy 2-core estimator needs the CPU more than the parallelism. It also keeps
            // files byte-identical whatever the machine's core count.
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size_bytes))
            .create(w)?;
        Ok(Self {
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            buf: Vec::with_capacity(256),
            messages: 0,
        })
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    fn channel(&mut self, topic: &str, msg_path: &str) -> Result<&mut ChannelState, LogError> {
        if !self.channels.contains_key(topic) {
            let (path, text) = crate::schema::MSG_DEFINITIONS
                .iter()
                .find(|(p, _)| *p == msg_path)
                .map(|(p, _)| (*p, schema_text_for(p)))
                .ok_or_else(|| LogError::UnknownType(msg_path.to_owned()))?;
            let text = text.ok_or_else(|| LogError::UnknownType(msg_path.to_owned()))?;
            let schema_id = match self.schemas.get(path) {
                Some(id) => *id,
                None => {
                    let id = self.writer.add_schema(
                        &ros2_type_name(path),
                        "ros2msg",
                        text.as_bytes(),
                    )?;
                    self.schemas.insert(path, id);
                    id
                }
            };
            let id = self
                .writer
                .add_channel(schema_id, topic, "cdr", &BTreeMap::new())?;
            self.channels.insert(
                topic.to_owned(),
                ChannelState {
                    id,
                    msg_path: path,
                    sequence: 0,
                },
            );
        }
        let state = self
            .channels
            .get_mut(topic)
            .expect("inserted above when missing");
        if state.msg_path != msg_path {
            return Err(LogError::TopicType {
                topic: topic.to_owned(),
                existing: state.msg_path.to_owned(),
                requested: msg_path.to_owned(),
            });
        }
        Ok(state)
    }

    /// Encodes and writes `msg` on `topic`.
    pub fn write<M: Message>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        msg: &M,
    ) -> Result<(), LogError> {
        let mut buf = std::mem::take(&mut self.buf);
        let result = encode_into(msg, &mut buf)
            .map_err(LogError::from)
            .and_then(|()| {
                self.write_payload(topic, M::MSG_PATH, log_time_ns, publish_time_ns, &buf)
            });
        self.buf = buf;
        result
    }

    /// Writes an already encoded payload (e.g. telemetry exactly as received) on `topic`,
    /// whose type is `msg_path` (`shoal_msgs/Imu`).
    pub fn write_payload(
        &mut self,
        topic: &str,
        msg_path: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), LogError> {
        let state = self.channel(topic, msg_path)?;
        let header = mcap::records::MessageHeader {
            channel_id: state.id,
            sequence: state.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        state.sequence = state.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(&header, payload)?;
        self.messages += 1;
        Ok(())
    }

    /// Writes a metadata record (e.g. `shoal.config` with the configuration).
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        self.writer.write_metadata(&mcap::records::Metadata {
            name: name.to_owned(),
            metadata,
        })?;
        Ok(())
    }

    /// Closes the open chunk and flushes it to the file: a reader sees everything so far.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Writes the summary and footer; the file is complete.
    pub fn finish(mut self) -> Result<(), LogError> {
        self.writer.finish()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Heading, Imu, MsgHeader};

    #[test]
    fn writes_readable_channels_per_topic_with_ros2_schemas() {
        let mut bytes = std::io::Cursor::new(Vec::new());
        let mut log = McapLog::new(&mut bytes, LogOptions::default()).unwrap();
        let imu = Imu {
            header: MsgHeader::new(5, 1),
            ..Default::default()
        };
        log.write("shoal/f/vehicles/a/telemetry/imu", 10, 5, &imu)
            .unwrap();
        log.write("shoal/f/vehicles/b/telemetry/imu", 11, 6, &imu)
            .unwrap();
        let heading = Heading::default();
        log.write("shoal/f/vehicles/a/telemetry/heading", 12, 7, &heading)
            .unwrap();
        let err = log
            .write("shoal/f/vehicles/a/telemetry/imu", 13, 8, &heading)
            .unwrap_err();
        assert!(matches!(err, LogError::TopicType { .. }), "{err}");
        log.write_metadata("shoal.config", BTreeMap::from([("k".into(), "v".into())]))
            .unwrap();
        assert_eq!(log.messages(), 3);
        log.finish().unwrap();

        let data = bytes.into_inner();
        let summary = mcap::Summary::read(&data).unwrap().unwrap();
        assert_eq!(summary.channels.len(), 3);
        assert_eq!(
            summary.schemas.len(),
            2,
            "one schema per type, shared by channels"
        );
        let schema = summary
            .schemas
            .values()
            .find(|s| s.name == "shoal_msgs/msg/Imu")
            .unwrap();
        assert_eq!(schema.encoding, "ros2msg");
        assert!(
            std::str::from_utf8(&schema.data)
                .unwrap()
                .contains("MSG: shoal_msgs/MsgHeader")
        );
        let msgs: Vec<_> = mcap::MessageStream::new(&data)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(msgs.len(), 3);
        assert_eq!(msgs[0].channel.topic, "shoal/f/vehicles/a/telemetry/imu");
        assert_eq!(msgs[0].log_time, 10);
        assert_eq!(msgs[0].publish_time, 5);
        let back: Imu = crate::decode(&msgs[0].data).unwrap();
        assert_eq!(back, imu);
    }
}
