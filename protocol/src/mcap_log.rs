//! Writing Shoal messages to MCAP (feature `mcap`).
//!
//! Layout, shared by `shoal sim`, the estimator's logger and replay: one channel per Zenoh
//! key, with the key as topic; each channel's schema is the message's `ros2msg` text
//! ([`crate::schema_text`]) and its message encoding `cdr`, so Foxglove and `mcap-ros2-support`
//! decode every message without Shoal. `log_time` is when the message was received (for a
//! simulation: its arrival time), `publish_time` its measurement stamp. Chunks are
//! zstd-compressed, each followed by its message indexes; the summary repeats the schemas
//! and channels and carries the statistics, chunk and metadata indexes, and summary offsets.
//! [`McapLog::flush`] closes the open chunk so that a reader sees everything written so far
//! even if the process dies before [`McapLog::finish`].
//!
//! Why the writer is our own and not `mcap::Writer` (which we still use to read): that
//! writer streams every record through a zstd stream (one `ZSTD_compressStream2` call per
//! field write) and keeps B-tree and SipHash bookkeeping per message. At a thousand
//! vehicles (about 140 000 records/s) it is the largest single share of the estimator's
//! CPU; on one second of a 1000-vehicle log it is 3.9x slower than this writer
//! (docs/performance.md, "MCAP writer"). Here a chunk is assembled uncompressed in memory,
//! compressed in one call and written with its message indexes in one write; per message
//! the work is a copy and two vector pushes. The format is the MCAP specification's
//! (<https://mcap.dev/spec>); the tests read the files back with the `mcap` crate, linearly
//! and through the indexes, and the interop tests with Python's `mcap`.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::codec::{EncodeError, Message, encode_into};
use crate::mcap_spool::Spool;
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
    /// Writing to the file (or compressing a chunk) failed.
    #[error("MCAP write failed: {0}")]
    Io(#[from] std::io::Error),
    /// MCAP numbers channels with 16 bits.
    #[error("too many channels: MCAP allows {max}", max = u16::MAX)]
    TooManyChannels,
    /// A write named a channel id this file has not declared.
    #[error("channel {0} is not declared in this file")]
    UnknownChannel(u16),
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

use crate::mcap_scan::MCAP_MAGIC as MAGIC;

/// Record opcodes (MCAP specification, "Records").
mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

fn put_u16(b: &mut Vec<u8>, v: u16) {
    b.extend_from_slice(&v.to_le_bytes());
}
fn put_u32(b: &mut Vec<u8>, v: u32) {
    b.extend_from_slice(&v.to_le_bytes());
}
fn put_u64(b: &mut Vec<u8>, v: u64) {
    b.extend_from_slice(&v.to_le_bytes());
}
fn put_str(b: &mut Vec<u8>, s: &str) {
    put_u32(b, s.len() as u32);
    b.extend_from_slice(s.as_bytes());
}

/// Writes a length-prefixed field (map or array) whose content `f` appends.
fn put_prefixed_u32(b: &mut Vec<u8>, f: impl FnOnce(&mut Vec<u8>)) {
    let at = b.len();
    put_u32(b, 0);
    f(b);
    let len = (b.len() - at - 4) as u32;
    b[at..at + 4].copy_from_slice(&len.to_le_bytes());
}

/// Appends one record: opcode, u64 length, then the content `f` appends.
fn put_record(b: &mut Vec<u8>, opcode: u8, f: impl FnOnce(&mut Vec<u8>)) {
    b.push(opcode);
    let at = b.len();
    put_u64(b, 0);
    f(b);
    let len = (b.len() - at - 8) as u64;
    b[at..at + 8].copy_from_slice(&len.to_le_bytes());
}

fn put_string_map(b: &mut Vec<u8>, map: &BTreeMap<String, String>) {
    put_prefixed_u32(b, |b| {
        for (k, v) in map {
            put_str(b, k);
            put_str(b, v);
        }
    });
}

/// The file: every byte goes through here, so the position and the data section's CRC
/// are always known (no `Seek` needed).
struct Out<W: Write> {
    w: W,
    position: u64,
    crc: crc32fast::Hasher,
}

impl<W: Write> Out<W> {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.w.write_all(bytes)?;
        self.crc.update(bytes);
        self.position += bytes.len() as u64;
        Ok(())
    }
}

struct SchemaEntry {
    id: u16,
    name: String,
    text: &'static str,
}

/// What the writer keeps of a channel until the summary: its record waits in a spool.
struct ChannelEntry {
    msg_path: &'static str,
    /// Sequence number of the next message.
    sequence: u32,
    /// Messages written.
    count: u64,
}

struct MetadataIndexEntry {
    offset: u64,
    length: u64,
    name: String,
}

fn widen((a, b): (u64, u64), t: u64) -> (u64, u64) {
    (a.min(t), b.max(t))
}

/// An MCAP file being written.
pub struct McapLog<W: Write> {
    out: Out<W>,
    options: LogOptions,
    compressor: zstd::bulk::Compressor<'static>,
    schema_ids: HashMap<&'static str, u16>,
    schemas: Vec<SchemaEntry>,
    /// Topic to channel id: one lookup per message, with `foldhash` because SipHash over
    /// the key was a measurable share of the logger.
    channels: HashMap<Box<str>, u16, foldhash::fast::FixedState>,
    /// Channel `id` is at `id - 1` (0 is left unused, as `mcap::Writer` does).
    channel_list: Vec<ChannelEntry>,
    /// Uncompressed records of the open chunk.
    chunk: Vec<u8>,
    chunk_bounds: Option<(u64, u64)>,
    /// Message index entries (log time, offset in the chunk) of the open chunk, per channel.
    chunk_entries: Vec<Vec<(u64, u64)>>,
    /// Channels with entries in the open chunk.
    chunk_channels: Vec<u16>,
    /// The finished chunk and its message indexes, written in one call.
    scratch: Vec<u8>,
    compressed: Vec<u8>,
    /// The summary's chunk index records, serialized as each chunk is written: 10 bytes
    /// per channel of each chunk, which at 1000 vehicles (about 4 000 channels a chunk)
    /// would be the largest part of the writer's memory, growing until the summary.
    chunk_indexes: Spool,
    /// The chunk index record being built (kept only once its chunk is written).
    chunk_index: Vec<u8>,
    /// The summary's channel records, one per channel declared.
    channel_records: Spool,
    /// Channels whose topic was released while their entries were in the open chunk: their
    /// entry buffers are freed once it is written.
    released: Vec<u16>,
    chunk_count: u32,
    metadata_indexes: Vec<MetadataIndexEntry>,
    message_bounds: Option<(u64, u64)>,
    buf: Vec<u8>,
    messages: u64,
    finished: bool,
}

impl McapLog<BufWriter<File>> {
    /// Creates (truncates) the file at `path`.
    pub fn create(path: impl AsRef<Path>, options: LogOptions) -> Result<Self, LogError> {
        let path = path.as_ref();
        let create = |source| LogError::Create {
            path: path.display().to_string(),
            source,
        };
        let file = File::create(path).map_err(create)?;
        let spools = (
            Spool::beside(path, "chunk-index").map_err(create)?,
            Spool::beside(path, "channels").map_err(create)?,
        );
        Self::with_spools(BufWriter::with_capacity(1 << 16, file), options, spools)
    }
}

impl<W: Write> McapLog<W> {
    /// Starts a log on `w`: writes the magic and the header record. The summary's records
    /// wait in memory ([`McapLog::create`] keeps them in files).
    pub fn new(w: W, options: LogOptions) -> Result<Self, LogError> {
        Self::with_spools(w, options, (Spool::memory(), Spool::memory()))
    }

    fn with_spools(
        w: W,
        options: LogOptions,
        (chunk_indexes, channel_records): (Spool, Spool),
    ) -> Result<Self, LogError> {
        let mut out = Out {
            w,
            position: 0,
            crc: crc32fast::Hasher::new(),
        };
        let mut b = MAGIC.to_vec();
        put_record(&mut b, op::HEADER, |b| {
            put_str(b, "ros2");
            put_str(b, concat!("shoal ", env!("CARGO_PKG_VERSION")));
        });
        out.write(&b)?;
        // Single-threaded, on the writing thread: a busy 2-core estimator needs the CPU
        // more than the parallelism, and files stay byte-identical on any machine.
        let compressor = zstd::bulk::Compressor::new(options.zstd_level as i32)?;
        let chunk_capacity = options.chunk_size_bytes.min(1 << 26) as usize + (1 << 12);
        Ok(Self {
            out,
            options,
            compressor,
            schema_ids: HashMap::new(),
            schemas: Vec::new(),
            channels: HashMap::with_hasher(foldhash::fast::FixedState::default()),
            channel_list: Vec::new(),
            chunk: Vec::with_capacity(chunk_capacity),
            chunk_bounds: None,
            chunk_entries: Vec::new(),
            chunk_channels: Vec::new(),
            scratch: Vec::new(),
            compressed: Vec::new(),
            chunk_indexes,
            chunk_index: Vec::new(),
            channel_records,
            released: Vec::new(),
            chunk_count: 0,
            metadata_indexes: Vec::new(),
            message_bounds: None,
            buf: Vec::with_capacity(256),
            messages: 0,
            finished: false,
        })
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// The id of `topic`'s channel, declared (schema and channel records into the open
    /// chunk) on first use.
    fn channel(&mut self, topic: &str, msg_path: &str) -> Result<u16, LogError> {
        let id = match self.channels.get(topic) {
            Some(&id) => id,
            None => self.declare(topic, msg_path)?,
        };
        let existing = self.channel_list[usize::from(id - 1)].msg_path;
        if existing != msg_path {
            return Err(LogError::TopicType {
                topic: topic.to_owned(),
                existing: existing.to_owned(),
                requested: msg_path.to_owned(),
            });
        }
        Ok(id)
    }

    fn declare(&mut self, topic: &str, msg_path: &str) -> Result<u16, LogError> {
        let (path, text) = crate::schema::MSG_DEFINITIONS
            .iter()
            .find(|(p, _)| *p == msg_path)
            .map(|(p, _)| (*p, schema_text_for(p)))
            .ok_or_else(|| LogError::UnknownType(msg_path.to_owned()))?;
        let text = text.ok_or_else(|| LogError::UnknownType(msg_path.to_owned()))?;
        if self.channel_list.len() >= usize::from(u16::MAX) {
            return Err(LogError::TooManyChannels);
        }
        let schema_id = match self.schema_ids.get(path) {
            Some(id) => *id,
            None => {
                // At most one schema per message type: far below u16::MAX.
                let id = self.schemas.len() as u16 + 1;
                let schema = SchemaEntry {
                    id,
                    name: ros2_type_name(path),
                    text,
                };
                put_schema(&mut self.chunk, &schema);
                self.schemas.push(schema);
                self.schema_ids.insert(path, id);
                id
            }
        };
        let id = self.channel_list.len() as u16 + 1;
        let start = self.chunk.len();
        put_channel(&mut self.chunk, id, schema_id, topic);
        self.channel_records.append(&self.chunk[start..])?;
        self.channel_list.push(ChannelEntry {
            msg_path: path,
            sequence: 0,
            count: 0,
        });
        self.chunk_entries.push(Vec::new());
        self.channels.insert(topic.into(), id);
        Ok(id)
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
        let id = self.channel(topic, msg_path)?;
        self.write_to_channel(id, log_time_ns, publish_time_ns, payload)
    }

    /// The id of `topic`'s channel (of type `msg_path`) in this file, declared on first
    /// use, for [`write_to_channel`](Self::write_to_channel): a writer that keeps the ids
    /// skips the per-message topic lookup.
    pub fn channel_id(&mut self, topic: &str, msg_path: &str) -> Result<u16, LogError> {
        self.channel(topic, msg_path)
    }

    /// Channels declared in this file so far (MCAP numbers them with 16 bits).
    pub fn channel_count(&self) -> usize {
        self.channel_list.len()
    }

    /// Writes an already encoded payload on a channel of this file, `id` from
    /// [`channel_id`](Self::channel_id).
    pub fn write_to_channel(
        &mut self,
        id: u16,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), LogError> {
        if id == 0 || usize::from(id) > self.channel_list.len() {
            return Err(LogError::UnknownChannel(id));
        }
        let slot = usize::from(id - 1);
        let channel = &mut self.channel_list[slot];
        let sequence = channel.sequence;
        channel.sequence = sequence.wrapping_add(1);
        channel.count += 1;
        let entries = &mut self.chunk_entries[slot];
        if entries.is_empty() {
            self.chunk_channels.push(id);
        }
        entries.push((log_time_ns, self.chunk.len() as u64));
        put_record(&mut self.chunk, op::MESSAGE, |b| {
            put_u16(b, id);
            put_u32(b, sequence);
            put_u64(b, log_time_ns);
            put_u64(b, publish_time_ns);
            b.extend_from_slice(payload);
        });
        let t = log_time_ns;
        self.chunk_bounds = Some(self.chunk_bounds.map_or((t, t), |m| widen(m, t)));
        self.message_bounds = Some(self.message_bounds.map_or((t, t), |m| widen(m, t)));
        self.messages += 1;
        if self.chunk.len() as u64 >= self.options.chunk_size_bytes {
            self.finish_chunk()?;
        }
        Ok(())
    }

    /// Compresses the open chunk and writes it, followed by its message indexes.
    fn finish_chunk(&mut self) -> Result<(), LogError> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let uncompressed_crc = crc32fast::hash(&self.chunk);
        self.compressed.clear();
        self.compressed
            .reserve(zstd::zstd_safe::compress_bound(self.chunk.len()));
        self.compressor
            .compress_to_buffer(&self.chunk[..], &mut self.compressed)?;
        // Schema and channel records alone make a chunk without messages; its time range
        // is then (0, 0), as `mcap::Writer` writes it.
        let bounds = self.chunk_bounds.unwrap_or((0, 0));
        let offset = self.out.position;
        let b = &mut self.scratch;
        b.clear();
        put_record(b, op::CHUNK, |b| {
            put_u64(b, bounds.0);
            put_u64(b, bounds.1);
            put_u64(b, self.chunk.len() as u64);
            put_u32(b, uncompressed_crc);
            put_str(b, "zstd");
            put_u64(b, self.compressed.len() as u64);
            b.extend_from_slice(&self.compressed);
        });
        let length = b.len() as u64;
        self.chunk_channels.sort_unstable();
        // The chunk's index record goes straight into the summary's bytes, its offsets map
        // filled in as the message indexes are written.
        let (compressed_size, uncompressed_size) =
            (self.compressed.len() as u64, self.chunk.len() as u64);
        let (channels, chunk_entries) = (&self.chunk_channels, &mut self.chunk_entries);
        self.chunk_index.clear();
        put_record(&mut self.chunk_index, op::CHUNK_INDEX, |ci| {
            put_u64(ci, bounds.0);
            put_u64(ci, bounds.1);
            put_u64(ci, offset);
            put_u64(ci, length);
            put_prefixed_u32(ci, |ci| {
                for &id in channels {
                    put_u16(ci, id);
                    put_u64(ci, offset + b.len() as u64);
                    let entries = &mut chunk_entries[usize::from(id - 1)];
                    put_record(b, op::MESSAGE_INDEX, |b| {
                        put_u16(b, id);
                        put_u32(b, (entries.len() * 16) as u32);
                        for &(t, o) in entries.iter() {
                            put_u64(b, t);
                            put_u64(b, o);
                        }
                    });
                    entries.clear();
                }
            });
            put_u64(ci, b.len() as u64 - length); // message index length
            put_str(ci, "zstd");
            put_u64(ci, compressed_size);
            put_u64(ci, uncompressed_size);
        });
        // No index record for a chunk that did not reach the file.
        self.out.write(&self.scratch)?;
        self.chunk_indexes.append(&self.chunk_index)?;
        self.chunk_count += 1;
        self.chunk.clear();
        self.chunk_channels.clear();
        self.chunk_bounds = None;
        for id in self.released.drain(..) {
            self.chunk_entries[usize::from(id - 1)] = Vec::new();
        }
        Ok(())
    }

    /// Forgets `topic` (a vehicle that left): its channel stays in the file, the memory of
    /// its lookup and entry buffers is freed, and a later message on the topic declares a
    /// new channel. False when the topic has no channel in this file.
    pub fn release_topic(&mut self, topic: &str) -> bool {
        let Some(id) = self.channels.remove(topic) else {
            return false;
        };
        let entries = &mut self.chunk_entries[usize::from(id - 1)];
        if entries.is_empty() {
            *entries = Vec::new();
        } else {
            self.released.push(id);
        }
        true
    }

    /// Writes a metadata record (e.g. `shoal.config` with the configuration), after
    /// closing the open chunk.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        self.finish_chunk()?;
        let offset = self.out.position;
        let mut b = Vec::new();
        put_record(&mut b, op::METADATA, |b| {
            put_str(b, name);
            put_string_map(b, &metadata);
        });
        self.out.write(&b)?;
        self.metadata_indexes.push(MetadataIndexEntry {
            offset,
            length: b.len() as u64,
            name: name.to_owned(),
        });
        Ok(())
    }

    /// Closes the open chunk and flushes it to the file: a reader sees everything so far.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.finish_chunk()?;
        self.out.w.flush()?;
        Ok(())
    }

    /// Writes the data end, the summary and the footer; the file is complete.
    pub fn finish(mut self) -> Result<(), LogError> {
        self.finish_chunk()?;
        let mut b = Vec::new();
        let data_section_crc = self.out.crc.clone().finalize();
        put_record(&mut b, op::DATA_END, |b| put_u32(b, data_section_crc));
        self.out.write(&b)?;

        let summary_start = self.out.position;
        let mut schemas = Vec::new();
        for schema in &self.schemas {
            put_schema(&mut schemas, schema);
        }
        let mut statistics = Vec::new();
        let bounds = self.message_bounds.unwrap_or((0, 0));
        put_record(&mut statistics, op::STATISTICS, |s| {
            put_u64(s, self.messages);
            put_u16(s, self.schemas.len() as u16);
            put_u32(s, self.channel_list.len() as u32);
            put_u32(s, 0); // attachments
            put_u32(s, self.metadata_indexes.len() as u32);
            put_u32(s, self.chunk_count);
            put_u64(s, bounds.0);
            put_u64(s, bounds.1);
            put_prefixed_u32(s, |s| {
                for (i, channel) in self.channel_list.iter().enumerate() {
                    put_u16(s, i as u16 + 1);
                    put_u64(s, channel.count);
                }
            });
        });
        let mut metadata = Vec::new();
        for m in &self.metadata_indexes {
            put_record(&mut metadata, op::METADATA_INDEX, |s| {
                put_u64(s, m.offset);
                put_u64(s, m.length);
                put_str(s, &m.name);
            });
        }
        // The summary's groups in file order: (opcode, file offset, length) of each that
        // is not empty. The channel and chunk index records come from their spools.
        let mut groups = Vec::new();
        let mut position = summary_start;
        for (opcode, length) in [
            (op::SCHEMA, schemas.len() as u64),
            (op::CHANNEL, self.channel_records.len()),
            (op::STATISTICS, statistics.len() as u64),
            (op::CHUNK_INDEX, self.chunk_indexes.len()),
            (op::METADATA_INDEX, metadata.len() as u64),
        ] {
            if length > 0 {
                groups.push((opcode, position, length));
            }
            position += length;
        }
        let summary_offset_start = position;
        let mut tail = Vec::new();
        for (opcode, start, length) in groups {
            put_record(&mut tail, op::SUMMARY_OFFSET, |s| {
                s.push(opcode);
                put_u64(s, start);
                put_u64(s, length);
            });
        }
        // The footer's CRC covers the summary up to and including summary_offset_start.
        tail.push(op::FOOTER);
        put_u64(&mut tail, 20);
        put_u64(&mut tail, summary_start);
        put_u64(&mut tail, summary_offset_start);
        let mut crc = crc32fast::Hasher::new();
        let out = &mut self.out;
        let mut emit = |bytes: &[u8]| {
            crc.update(bytes);
            out.write(bytes)
        };
        emit(&schemas)?;
        self.channel_records.replay(&mut emit)?;
        emit(&statistics)?;
        self.chunk_indexes.replay(&mut emit)?;
        emit(&metadata)?;
        emit(&tail)?;
        let mut end = Vec::new();
        put_u32(&mut end, crc.finalize());
        end.extend_from_slice(MAGIC);
        self.out.write(&end)?;
        self.out.w.flush()?;
        self.finished = true;
        Ok(())
    }
}

/// A log dropped without [`McapLog::finish`] (an error path) still gets its open chunk
/// written, so no message handed to it is lost; it has no summary, and readers see a file
/// cut short (as after a crash) rather than a complete one.
impl<W: Write> Drop for McapLog<W> {
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.finish_chunk();
            let _ = self.out.w.flush();
        }
    }
}

fn put_schema(b: &mut Vec<u8>, schema: &SchemaEntry) {
    put_record(b, op::SCHEMA, |b| {
        put_u16(b, schema.id);
        put_str(b, &schema.name);
        put_str(b, "ros2msg");
        put_u32(b, schema.text.len() as u32);
        b.extend_from_slice(schema.text.as_bytes());
    });
}

fn put_channel(b: &mut Vec<u8>, id: u16, schema_id: u16, topic: &str) {
    put_record(b, op::CHANNEL, |b| {
        put_u16(b, id);
        put_u16(b, schema_id);
        put_str(b, topic);
        put_str(b, "cdr");
        put_u32(b, 0); // no channel metadata
    });
}

#[cfg(test)]
mod tests;
