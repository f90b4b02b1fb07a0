//! The MCAP logger: one thread owns the file, producers (Zenoh callbacks, workers) hand it
//! encoded messages through a bounded queue.
//!
//! - Layout: [`shoal_protocol::McapLog`] (one channel per key, `ros2msg` schemas, zstd
//!   chunks); a `shoal.config` metadata record at the start of every file.
//! - Crash safety: the open chunk is closed and written at least every
//!   `flush_interval_s` (<= 2 s), so after `kill -9` the file reads up to the last flush
//!   ([`shoal_protocol::read_log`] reads such files and says they were cut short).
//! - Rotation: by size (MiB of message payload) or by time; files are `fleet.mcap`,
//!   `fleet.1.mcap`, `fleet.2.mcap`, ...
//! - A full queue makes producers wait (nothing is lost); the waits are counted.
//! - Topics are registered once ([`LogSender::register`]) and named on the queue by a
//!   [`TopicId`].

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{
    Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError, sync_channel,
};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use shoal_protocol::{LogError, LogOptions, McapLog};
use tracing::{info, warn};

use crate::config::LogSettings;

/// Why logging failed.
#[derive(Debug, thiserror::Error)]
pub enum LoggerError {
    /// The log directory could not be created.
    #[error("cannot create log directory {path}: {source}")]
    Dir {
        /// The directory.
        path: PathBuf,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// Writing a file failed.
    #[error("MCAP log {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: LogError,
    },
    /// The logger thread panicked.
    #[error("the logger thread panicked")]
    Panicked,
    /// Another process holds the log directory's lock.
    #[error(
        "another Shoal process is logging to {dir} (it holds {lock}): stop it, or give this one another log directory"
    )]
    Locked {
        /// The log directory.
        dir: PathBuf,
        /// The lock file.
        lock: PathBuf,
    },
    /// An item named a topic that this logger's registry does not hold (a [`TopicId`]
    /// of another logger).
    #[error("topic id {0} is not registered with this logger")]
    UnknownTopic(u32),
}

impl LoggerError {
    /// Whether the error is about one record (it is dropped, the file goes on), not the
    /// file (which then cannot be written).
    fn is_about_the_record(&self) -> bool {
        match self {
            Self::UnknownTopic(_) => true,
            Self::Write { source, .. } => matches!(
                source,
                LogError::TopicType { .. }
                    | LogError::UnknownType(_)
                    | LogError::TooManyChannels
                    | LogError::Encode(_)
                    | LogError::UnknownChannel(_)
            ),
            _ => false,
        }
    }
}

/// A topic of the log (key and message type) as registered with the logger
/// ([`LogSender::register`]). Items carry this id instead of the topic: per message the
/// producer copies four bytes where it shared a string, whose reference count bounced
/// between the workers' and the logger's cores (a tenth of a worker's samples at a
/// thousand vehicles), and the logger indexes a table where it hashed the key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TopicId(u32);

/// The registry behind [`TopicId`]s, shared by a logger and its producers. Locked once
/// per registration and once per topic and file by the logger, never per message. The
/// topics of a vehicle that left are retired ([`LogBatcher::retire`]) and their ids reused,
/// so that it holds the topics of the vehicles present, not of every vehicle ever seen.
#[derive(Debug, Default)]
struct Topics {
    /// Key to its registrations (one per message type it was registered with).
    ids: HashMap<Arc<str>, Vec<(&'static str, TopicId)>>,
    /// Id `i` is `entries[i]`; `None` once released.
    entries: Vec<Option<(Arc<str>, &'static str)>>,
    /// Released ids, for reuse.
    free: Vec<TopicId>,
}

impl Topics {
    fn register(&mut self, topic: &str, msg_path: &'static str) -> TopicId {
        if let Some(found) = self
            .ids
            .get(topic)
            .and_then(|v| v.iter().find(|(p, _)| *p == msg_path))
        {
            return found.1;
        }
        let topic: Arc<str> = topic.into();
        let id = match self.free.pop() {
            Some(id) => {
                self.entries[id.0 as usize] = Some((topic.clone(), msg_path));
                id
            }
            None => {
                // Ids are reused: far below u32::MAX in any run.
                let id =
                    TopicId(u32::try_from(self.entries.len()).expect("fewer than 2^32 topics"));
                self.entries.push(Some((topic.clone(), msg_path)));
                id
            }
        };
        self.ids.entry(topic).or_default().push((msg_path, id));
        id
    }

    /// Forgets the key of `id` (a later registration of it gets another id); the entry
    /// stays until the logger has written what was queued with it ([`Topics::release`]).
    fn retire(&mut self, id: TopicId) {
        let Some(Some((topic, _))) = self.entries.get(id.0 as usize) else {
            return;
        };
        if let Some(v) = self.ids.get_mut(topic) {
            v.retain(|(_, i)| *i != id);
            if v.is_empty() {
                let topic = topic.clone();
                self.ids.remove(&topic);
            }
        }
    }

    /// Frees a retired id for reuse (the logger, after its last record).
    fn release(&mut self, id: TopicId) {
        if let Some(entry) = self.entries.get_mut(id.0 as usize)
            && entry.take().is_some()
        {
            self.free.push(id);
        }
    }

    fn get(&self, id: TopicId) -> Option<(Arc<str>, &'static str)> {
        self.entries.get(id.0 as usize).cloned().flatten()
    }

    /// Topics registered now.
    #[cfg(test)]
    fn len(&self) -> usize {
        self.entries.iter().flatten().count()
    }
}

/// What the logger's queue carries: records, then topics whose last record they were.
#[derive(Debug, Default)]
struct LogBatch {
    items: Vec<LogItem>,
    retired: Vec<TopicId>,
}

/// One message to log.
#[derive(Debug, Clone)]
pub struct LogItem {
    /// The topic (Zenoh key and message type), from [`LogSender::register`].
    pub topic: TopicId,
    /// Receive time.
    pub log_time_ns: u64,
    /// Measurement stamp.
    pub publish_time_ns: u64,
    /// CDR payload exactly as on the wire.
    pub payload: Vec<u8>,
}

/// Counters shared between the logger and its producers.
#[derive(Debug, Default)]
pub struct LogCounters {
    /// Messages written.
    pub written: AtomicU64,
    /// Times a producer found the queue full and waited.
    pub queue_full_waits: AtomicU64,
    /// Messages that could not be written (after a write error).
    pub lost: AtomicU64,
    /// Chunk flushes.
    pub flushes: AtomicU64,
}

/// Items per batch on the logger's queue (see [`LogBatcher`]).
pub const LOG_BATCH_ITEMS: usize = 64;

/// How long the logger sleeps when its queue is empty. At a thousand vehicles' rates
/// (170 000 records/s) the queue holds about 170 records after it, far below any bound;
/// producers that find the queue full wait at most this long for room.
const LOG_POLL_INTERVAL: Duration = Duration::from_millis(1);

/// How often a logger whose writes fail tries a new file.
const LOG_RETRY_INTERVAL: Duration = Duration::from_secs(1);

/// Empty polls in a row (about this many ms without a record) after which the logger
/// waits on its queue instead, so that an idle service does not wake a thousand times a
/// second.
const LOG_IDLE_POLLS: u32 = 10;

/// A handle producers log through; cheap to clone.
///
/// The queue carries batches of up to [`LOG_BATCH_ITEMS`] items: one hand-over per
/// message cost a wake-up of the logger thread each, which at a thousand vehicles'
/// rates (170 000 records/s) was a large share of the logger's CPU.
#[derive(Debug, Clone)]
pub struct LogSender {
    tx: SyncSender<LogBatch>,
    counters: Arc<LogCounters>,
    topics: Arc<Mutex<Topics>>,
}

impl LogSender {
    /// The id of `topic` (a Zenoh key) with messages of type `msg_path`
    /// (`shoal_msgs/Imu`): the same id for the same pair, every time and from every clone.
    pub fn register(&self, topic: &str, msg_path: &'static str) -> TopicId {
        self.topics
            .lock()
            .expect("never poisoned: no panics while held")
            .register(topic, msg_path)
    }

    /// Queues `item` on its own, waiting for room if the queue is full. Returns false
    /// only when the logger has stopped. Producers of many items use a [`LogBatcher`].
    pub fn send(&self, item: LogItem) -> bool {
        self.send_batch(vec![item])
    }

    /// Queues a batch (at most [`LOG_BATCH_ITEMS`] items keeps the queue's bound in
    /// messages), waiting for room if the queue is full. Returns false only when the
    /// logger has stopped; the batch's items are then counted as lost.
    pub fn send_batch(&self, batch: Vec<LogItem>) -> bool {
        self.send_log_batch(LogBatch {
            items: batch,
            retired: Vec::new(),
        })
    }

    fn send_log_batch(&self, batch: LogBatch) -> bool {
        match self.tx.try_send(batch) {
            Ok(()) => true,
            Err(TrySendError::Full(batch)) => {
                self.counters
                    .queue_full_waits
                    .fetch_add(1, Ordering::Relaxed);
                match self.tx.send(batch) {
                    Ok(()) => true,
                    Err(e) => {
                        self.counters
                            .lost
                            .fetch_add(e.0.items.len() as u64, Ordering::Relaxed);
                        false
                    }
                }
            }
            Err(TrySendError::Disconnected(batch)) => {
                self.counters
                    .lost
                    .fetch_add(batch.items.len() as u64, Ordering::Relaxed);
                false
            }
        }
    }

    /// A batcher queuing through this sender.
    pub fn batcher(&self) -> LogBatcher {
        LogBatcher {
            sender: self.clone(),
            batch: Vec::with_capacity(LOG_BATCH_ITEMS),
        }
    }

    /// Messages waiting in the queue are not visible; this is the written count so far.
    pub fn counters(&self) -> &LogCounters {
        &self.counters
    }
}

/// Collects items and queues them [`LOG_BATCH_ITEMS`] at a time. The owner calls
/// [`LogBatcher::flush`] whenever it is about to wait (a worker whose input queue is
/// empty), so batching adds no latency to the log; dropping it flushes too.
#[derive(Debug)]
pub struct LogBatcher {
    sender: LogSender,
    batch: Vec<LogItem>,
}

impl LogBatcher {
    /// Adds `item`, queuing the batch when it is full.
    pub fn push(&mut self, item: LogItem) {
        self.batch.push(item);
        if self.batch.len() >= LOG_BATCH_ITEMS {
            self.flush();
        }
    }

    /// Queues what has been collected.
    pub fn flush(&mut self) {
        if !self.batch.is_empty() {
            let batch = std::mem::replace(&mut self.batch, Vec::with_capacity(LOG_BATCH_ITEMS));
            self.sender.send_batch(batch);
        }
    }

    /// [`LogSender::register`].
    pub fn register(&self, topic: &str, msg_path: &'static str) -> TopicId {
        self.sender.register(topic, msg_path)
    }

    /// Retires topics this batcher's owner will not log on again (a vehicle that left):
    /// queued behind what was collected, after which the logger frees them for reuse. A
    /// later registration of the same key gets a fresh id at once.
    pub fn retire(&mut self, ids: impl IntoIterator<Item = TopicId>) {
        let retired: Vec<TopicId> = ids.into_iter().collect();
        {
            let mut topics = self
                .sender
                .topics
                .lock()
                .expect("never poisoned: no panics while held");
            for &id in &retired {
                topics.retire(id);
            }
        }
        let items = std::mem::replace(&mut self.batch, Vec::with_capacity(LOG_BATCH_ITEMS));
        self.sender.send_log_batch(LogBatch { items, retired });
    }
}

impl Drop for LogBatcher {
    fn drop(&mut self) {
        self.flush();
    }
}

/// What a finished logger wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogReport {
    /// Files in the order written.
    pub files: Vec<PathBuf>,
    /// Messages written.
    pub messages: u64,
}

/// The logger thread and the producer handle.
#[derive(Debug)]
pub struct Logger {
    sender: Option<LogSender>,
    thread: Option<JoinHandle<Result<LogReport, LoggerError>>>,
    first_file: PathBuf,
    /// Held (locked) while the logger runs: one writer per directory.
    _lock: File,
}

/// The lock file in a log directory.
pub const LOCK_FILE_NAME: &str = ".shoal.lock";

/// Takes the directory's lock: a second process logging to it would write the same files.
fn lock_dir(dir: &Path) -> Result<File, LoggerError> {
    let lock = dir.join(LOCK_FILE_NAME);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock)
        .map_err(|source| LoggerError::Dir {
            path: lock.clone(),
            source,
        })?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(LoggerError::Locked {
            dir: dir.to_path_buf(),
            lock,
        }),
        Err(std::fs::TryLockError::Error(source)) => Err(LoggerError::Dir { path: lock, source }),
    }
}

/// The first file's name for this start: `file_name` unless a file of that name (or of
/// its rotation) exists, else `<stem>-<n>.mcap` with the first free `n`, so that a restart
/// never overwrites the log of an earlier run.
fn fresh_file_name(dir: &Path, file_name: &str) -> String {
    let stem = file_name.strip_suffix(".mcap").unwrap_or(file_name);
    let taken = |stem: &str| {
        dir.join(format!("{stem}.mcap")).exists() || dir.join(format!("{stem}.1.mcap")).exists()
    };
    if !taken(stem) {
        return file_name.to_owned();
    }
    (1u32..)
        .map(|n| format!("{stem}-{n}"))
        .find(|s| !taken(s))
        .map(|s| format!("{s}.mcap"))
        .expect("a free name")
}

impl Logger {
    /// Creates the directory and first file and starts the thread. `metadata` records
    /// (name -> key/value map) are written at the start of every file.
    pub fn start(
        settings: &LogSettings,
        metadata: BTreeMap<String, BTreeMap<String, String>>,
    ) -> Result<Self, LoggerError> {
        std::fs::create_dir_all(&settings.dir).map_err(|source| LoggerError::Dir {
            path: settings.dir.clone(),
            source,
        })?;
        let lock = lock_dir(&settings.dir)?;
        let mut settings = settings.clone();
        settings.file_name = fresh_file_name(&settings.dir, &settings.file_name);
        let topics = Arc::new(Mutex::new(Topics::default()));
        let mut writer = Writer {
            topics: topics.clone(),
            channels: Vec::new(),
            settings: settings.clone(),
            metadata,
            segment: 0,
            files: Vec::new(),
            log: None,
            bytes_in_file: 0,
            opened: Instant::now(),
            dirty: false,
            messages: 0,
        };
        writer.open_next()?;
        let first_file = writer.files[0].clone();
        // The bound is in messages; batches hold up to LOG_BATCH_ITEMS.
        let (tx, rx) = sync_channel(settings.queue_capacity.div_ceil(LOG_BATCH_ITEMS).max(1));
        let counters = Arc::new(LogCounters::default());
        let thread_counters = counters.clone();
        let thread = std::thread::Builder::new()
            .name("shoal-logger".into())
            .spawn(move || writer.run(rx, &thread_counters))
            .map_err(|source| LoggerError::Dir {
                path: PathBuf::from("<logger thread>"),
                source,
            })?;
        Ok(Self {
            sender: Some(LogSender {
                tx,
                counters,
                topics,
            }),
            thread: Some(thread),
            first_file,
            _lock: lock,
        })
    }

    /// A producer handle.
    pub fn sender(&self) -> LogSender {
        self.sender.clone().expect("present until finish")
    }

    /// The first file's path.
    pub fn first_file(&self) -> &Path {
        &self.first_file
    }

    /// Stops accepting messages once every producer handle is dropped, writes what is
    /// queued, and finishes the file (summary and footer).
    pub fn finish(mut self) -> Result<LogReport, LoggerError> {
        self.sender = None;
        self.thread
            .take()
            .expect("present until finish")
            .join()
            .map_err(|_| LoggerError::Panicked)?
    }
}

struct Writer {
    topics: Arc<Mutex<Topics>>,
    /// Channel of each [`TopicId`] in the open file (0: not declared in it yet).
    channels: Vec<u16>,
    settings: LogSettings,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    segment: u32,
    files: Vec<PathBuf>,
    log: Option<McapLog<BufWriter<File>>>,
    bytes_in_file: u64,
    opened: Instant,
    dirty: bool,
    messages: u64,
}

/// Channels after which the logger starts a new file (MCAP allows 65 535 per file).
const MAX_CHANNELS_PER_FILE: usize = 65_000;

/// MCAP record overhead per message (opcode, length, channel, sequence, two times).
const MESSAGE_RECORD_BYTES: u64 = 31;

impl Writer {
    fn path_of(&self, segment: u32) -> PathBuf {
        let name = &self.settings.file_name;
        let name = if segment == 0 {
            name.clone()
        } else {
            let stem = name.strip_suffix(".mcap").unwrap_or(name);
            format!("{stem}.{segment}.mcap")
        };
        self.settings.dir.join(name)
    }

    fn err(&self, source: LogError) -> LoggerError {
        LoggerError::Write {
            path: self.files.last().cloned().unwrap_or_default(),
            source,
        }
    }

    fn open_next(&mut self) -> Result<(), LoggerError> {
        self.close()?;
        let path = self.path_of(self.segment);
        self.files.push(path.clone());
        let options = LogOptions {
            chunk_size_bytes: self.settings.chunk_size_kib * 1024,
            zstd_level: self.settings.zstd_level,
        };
        let mut log = McapLog::create(&path, options).map_err(|e| self.err(e))?;
        for (name, map) in &self.metadata {
            log.write_metadata(name, map.clone())
                .map_err(|e| self.err(e))?;
        }
        let mut segment = BTreeMap::new();
        segment.insert("index".into(), self.segment.to_string());
        if self.segment > 0 {
            segment.insert(
                "previous".into(),
                self.path_of(self.segment - 1).display().to_string(),
            );
        }
        log.write_metadata("shoal.segment", segment)
            .map_err(|e| self.err(e))?;
        // Make the header and metadata durable at once: an empty run is a readable file.
        log.flush().map_err(|e| self.err(e))?;
        self.log = Some(log);
        // A new file declares its channels afresh.
        self.channels.clear();
        self.segment += 1;
        self.bytes_in_file = 0;
        self.opened = Instant::now();
        Ok(())
    }

    /// A write failed: warns (once per failure, not per record) and returns when.
    fn failed(&mut self, error: &LoggerError) -> Instant {
        warn!(
            "{error}; log records are dropped and counted (log_errors) until a new file can be written, retried every {} s",
            LOG_RETRY_INTERVAL.as_secs()
        );
        Instant::now()
    }

    /// Abandons the failed file (it reads up to its last complete chunk) and opens the
    /// next one; a file that could not be opened is removed again, so that a full disk
    /// does not collect empty files.
    fn reopen(&mut self) -> Result<PathBuf, LoggerError> {
        self.log = None;
        match self.open_next() {
            Ok(()) => Ok(self.files.last().cloned().unwrap_or_default()),
            Err(e) => {
                self.log = None;
                if let Some(path) = self.files.pop() {
                    let _ = std::fs::remove_file(path);
                }
                Err(e)
            }
        }
    }

    fn close(&mut self) -> Result<(), LoggerError> {
        if let Some(log) = self.log.take() {
            log.finish().map_err(|e| self.err(e))?;
        }
        Ok(())
    }

    fn write(&mut self, item: &LogItem) -> Result<(), LoggerError> {
        let size_limit = self.settings.rotate_size_mib * 1024 * 1024;
        let rotate_s = self.settings.rotate_interval_s;
        if (size_limit > 0 && self.bytes_in_file >= size_limit)
            || (rotate_s > 0.0 && self.opened.elapsed().as_secs_f64() >= rotate_s)
        {
            self.open_next()?;
        }
        let slot = item.topic.0 as usize;
        let channel = match self.channels.get(slot) {
            Some(&id) if id != 0 => id,
            _ => {
                // A file holds at most 65 535 channels; vehicles that come and go keep
                // adding theirs, so a file near the limit is rotated.
                if self
                    .log
                    .as_ref()
                    .is_some_and(|l| l.channel_count() >= MAX_CHANNELS_PER_FILE)
                {
                    self.open_next()?;
                }
                let (topic, msg_path) = self
                    .topics
                    .lock()
                    .expect("never poisoned: no panics while held")
                    .get(item.topic)
                    .ok_or(LoggerError::UnknownTopic(item.topic.0))?;
                let log = self.log.as_mut().expect("open while running");
                let id = log.channel_id(&topic, msg_path).map_err(|e| self.err(e))?;
                if self.channels.len() <= slot {
                    self.channels.resize(slot + 1, 0);
                }
                self.channels[slot] = id;
                id
            }
        };
        let log = self.log.as_mut().expect("open while running");
        let result = log.write_to_channel(
            channel,
            item.log_time_ns,
            item.publish_time_ns,
            &item.payload,
        );
        result.map_err(|e| self.err(e))?;
        self.bytes_in_file += item.payload.len() as u64 + MESSAGE_RECORD_BYTES;
        self.dirty = true;
        self.messages += 1;
        Ok(())
    }

    fn flush(&mut self) -> Result<(), LoggerError> {
        if self.dirty {
            if let Some(log) = self.log.as_mut() {
                let result = log.flush();
                result.map_err(|e| self.err(e))?;
            }
            self.dirty = false;
        }
        Ok(())
    }

    fn run(
        mut self,
        rx: Receiver<LogBatch>,
        counters: &LogCounters,
    ) -> Result<LogReport, LoggerError> {
        let period = Duration::from_secs_f64(self.settings.flush_interval_s);
        let mut next_flush = Instant::now() + period;
        // Since when writes fail (a full disk, an I/O error): records are counted as lost
        // meanwhile, and a new file is tried every LOG_RETRY_INTERVAL.
        let mut failing: Option<Instant> = None;
        // A refused record (a foreign topic id, a second type on a topic) is warned of once.
        let mut refused_warned = false;
        // Consecutive polls that found the queue empty.
        let mut empty_polls = 0;
        loop {
            // Under load the queue is polled, not waited on: a producer's hand-over then
            // never has to wake this thread (a futex wake, and an inter-processor interrupt
            // when it sleeps on the other core), which workers that flush whenever their
            // input is empty did thousands of times a second. An idle logger waits instead
            // of polling forever; the first hand-over after the pause wakes it.
            let received = match rx.try_recv() {
                Ok(batch) => Some(batch),
                Err(TryRecvError::Disconnected) => break,
                Err(TryRecvError::Empty) if empty_polls < LOG_IDLE_POLLS => {
                    empty_polls += 1;
                    let timeout = next_flush.saturating_duration_since(Instant::now());
                    std::thread::sleep(timeout.min(LOG_POLL_INTERVAL));
                    None
                }
                Err(TryRecvError::Empty) => {
                    match rx.recv_timeout(next_flush.saturating_duration_since(Instant::now())) {
                        Ok(batch) => Some(batch),
                        Err(RecvTimeoutError::Timeout) => None,
                        Err(RecvTimeoutError::Disconnected) => break,
                    }
                }
            };
            if received.is_some() {
                empty_polls = 0;
            }
            if let Some(since) = failing
                && since.elapsed() >= LOG_RETRY_INTERVAL
            {
                failing = match self.reopen() {
                    Ok(path) => {
                        info!(file = %path.display(), "MCAP logging resumed in a new file");
                        None
                    }
                    Err(_) => Some(Instant::now()),
                };
            }
            let batch = received.unwrap_or_default();
            let mut written = 0;
            for item in &batch.items {
                if failing.is_some() {
                    counters.lost.fetch_add(1, Ordering::Relaxed);
                } else if let Err(e) = self.write(item) {
                    counters.lost.fetch_add(1, Ordering::Relaxed);
                    if e.is_about_the_record() {
                        if !refused_warned {
                            refused_warned = true;
                            warn!("a log record was refused and dropped (counted): {e}");
                        }
                    } else {
                        failing = Some(self.failed(&e));
                    }
                } else {
                    written += 1;
                }
            }
            counters.written.fetch_add(written, Ordering::Relaxed);
            if !batch.retired.is_empty() {
                let mut topics = self
                    .topics
                    .lock()
                    .expect("never poisoned: no panics while held");
                for id in batch.retired {
                    // The file forgets the topic too: its channel's memory is freed, and
                    // a vehicle that returns gets a new channel.
                    if let (Some((topic, _)), Some(log)) = (topics.get(id), self.log.as_mut()) {
                        log.release_topic(&topic);
                    }
                    topics.release(id);
                    if let Some(channel) = self.channels.get_mut(id.0 as usize) {
                        *channel = 0;
                    }
                }
            }
            if Instant::now() >= next_flush {
                if failing.is_none() {
                    match self.flush() {
                        Ok(()) => {
                            counters.flushes.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => failing = Some(self.failed(&e)),
                    }
                }
                next_flush = Instant::now() + period;
            }
        }
        if failing.is_some() {
            // Nothing more can be written to the damaged file: it reads up to its last
            // complete chunk; the loss is in the counters and was warned about.
            self.log = None;
            return Ok(LogReport {
                files: self.files,
                messages: self.messages,
            });
        }
        self.close()?;
        Ok(LogReport {
            files: self.files,
            messages: self.messages,
        })
    }
}

#[cfg(test)]
mod tests;
