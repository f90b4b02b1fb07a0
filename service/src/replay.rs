//! Offline replay: the live estimator's per-vehicle pipelines re-run on a logged MCAP file,
//! as fast as the machine allows, writing a new log with the live log's layout.
//!
//! ```text
//! caller thread: read_log_bytes (decompress, decode) -> blocks of records
//!   telemetry -> the vehicle's worker (`shoal_protocol::shard_of`, as live)
//!   truth, reference paths -> copied through
//!   the source's estimates, innovations, coefficients, statistics -> dropped (regenerated)
//! worker threads (own their vehicles' VehiclePipelines, as the live service's workers):
//!   telemetry copied, VehiclePipeline::handle, every PipelineOutput encoded for its key,
//!   per-vehicle statistics on the log-time grid
//! writer thread: merges the workers' outputs in input order -> McapLog
//! ```
//!
//! **Deterministic**: nothing written depends on the wall clock or on the thread count.
//! Every output carries the index of the input record that caused it and the writer merges
//! by that index, so the file is the same bytes with 1 or 8 threads. Times are the logged
//! ones: telemetry, truth and reference paths keep their log and publish times; an output
//! is logged at the log time of the telemetry message that triggered it plus 1 ns (after
//! its trigger, as a live estimate is published after its trigger was received), with its
//! own stamp as publish time.
//!
//! **Same pipelines as live**: each vehicle's [`VehiclePipeline`] is built from the same
//! [`PipelineConfig`] ([`pipeline_config`]) and [`DescriptionCache`] rules and fed that
//! vehicle's telemetry in log order, which is the order the live worker processed it in
//! (the live worker logs each message just before handling it). Filters are forgotten after
//! `idle_timeout_s` of *log* time without a message of the vehicle (live: of wall time).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::{Duration, Instant};

use shoal_protocol::keys;
use shoal_protocol::{
    EstimatorStatistics, Id, LogEntry, LogError, LogOptions, LogRecord, LogSummary, McapLog,
    Message, MsgHeader, ReadError, Telemetry, TelemetryKind, VehicleStatistics, encode_into,
    shard_of,
};
use tracing::warn;

use crate::config::{ConfigError, DescriptionCache, ServiceConfig};
use crate::pipeline::{
    ModelKind, NeuralBatch, PipelineConfig, PipelineCounters, PipelineOutput, VehiclePipeline,
    neural_batch_candidates, predict_neural_batch,
};
use crate::screen::{Screened, StampScreen};
use crate::service::{ServiceError, pipeline_config};
use crate::stats::{LatencyHistogram, estimate_latency_ns};

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The input could not be read (or is not MCAP).
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The pipeline settings could not be built (e.g. the neural network did not load).
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// Writing the output failed.
    #[error("writing {path}: {source}")]
    Write {
        /// The output file.
        path: PathBuf,
        /// Why.
        #[source]
        source: LogError,
    },
    /// The output would overwrite the input.
    #[error("the output {0} is the input file")]
    SameFile(PathBuf),
    /// A replay thread panicked.
    #[error("replay thread panicked: {0}")]
    Thread(String),
}

/// The `shoal.config` metadata record: the configuration a live run used.
pub const CONFIG_METADATA: &str = "shoal.config";
/// The `shoal.replay` metadata record of a replay's output: what was replayed.
pub const REPLAY_METADATA: &str = "shoal.replay";

/// A log to replay, read into memory, with what its metadata says.
#[derive(Debug)]
pub struct ReplaySource {
    path: PathBuf,
    bytes: Vec<u8>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    log_time_span: Option<(u64, u64)>,
}

impl ReplaySource {
    /// Reads the file at `path` (an MCAP log: a `shoal sim` run, an estimator or demo log, a
    /// replay). Its metadata and log-time span come from a scan of the top-level records,
    /// so a truncated file has them too, up to its last complete chunk.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ReplayError> {
        let path = path.as_ref().to_path_buf();
        let bytes = std::fs::read(&path).map_err(|source| ReadError::Io {
            path: path.display().to_string(),
            source,
        })?;
        if !bytes.starts_with(shoal_protocol::MCAP_MAGIC) {
            return Err(ReadError::NotMcap {
                path: path.display().to_string(),
            }
            .into());
        }
        let scan = shoal_protocol::scan_log(&bytes);
        Ok(Self {
            path,
            bytes,
            metadata: scan.metadata,
            log_time_span: scan.log_time_span,
        })
    }

    /// The path it was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Metadata records by name (`shoal.config`, `shoal.sim`, ...).
    pub fn metadata(&self) -> &BTreeMap<String, BTreeMap<String, String>> {
        &self.metadata
    }

    /// First and last message log time (from the chunk headers), when known.
    pub fn log_time_span(&self) -> Option<(u64, u64)> {
        self.log_time_span
    }

    /// The configuration of the live run that wrote the log (its `shoal.config` record,
    /// see [`ServiceConfig::from_logged_toml`]): `None` for logs without one (`shoal sim`).
    pub fn logged_config(&self) -> Option<Result<ServiceConfig, ConfigError>> {
        let toml = self.metadata.get(CONFIG_METADATA)?.get("toml")?;
        Some(ServiceConfig::from_logged_toml(
            toml,
            &format!("{} (shoal.config)", self.path.display()),
        ))
    }
}

/// How to replay.
#[derive(Debug, Clone)]
pub struct ReplaySettings {
    /// The estimator configuration: models, rate, filter, noise settings, vehicle
    /// descriptions, neural network, idle timeout, statistics period, output chunking.
    pub config: ServiceConfig,
    /// Pipeline threads (vehicles are partitioned over them); 0 = one per core. The output
    /// does not depend on it.
    pub threads: usize,
}

/// Busy time of each stage: where a replay's time went.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayTimings {
    /// Wall time of the whole replay.
    pub wall: Duration,
    /// Reading: decompression, decoding and routing (the caller thread, excluding waits
    /// for the workers).
    pub read: Duration,
    /// Each pipeline thread's time spent on its vehicles (filters, encoding the outputs).
    pub pipelines: Vec<Duration>,
    /// The writer: merging, MCAP records, zstd compression, file writes.
    pub write: Duration,
    /// On-CPU time of the reading thread (Linux `/proc/thread-self/schedstat`; zero
    /// elsewhere): unlike the busy times, not inflated by waiting for a core.
    pub read_cpu: Duration,
    /// On-CPU time of each pipeline thread.
    pub pipelines_cpu: Vec<Duration>,
    /// On-CPU time of the writer thread.
    pub write_cpu: Duration,
}

/// On-CPU time of the calling thread, where the OS tells it.
fn thread_cpu() -> Duration {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .map_or(Duration::ZERO, Duration::from_nanos)
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayReport {
    /// Telemetry messages replayed (all copied to the output).
    pub telemetry: u64,
    /// Ground-truth and reference-path messages copied through.
    pub copied: u64,
    /// Messages of the source's own outputs (estimates, innovations, coefficients,
    /// statistics) not copied: the replay regenerates them.
    pub replaced: u64,
    /// Estimates written.
    pub estimates: u64,
    /// Innovations written (`log.innovations`).
    pub innovations: u64,
    /// Coefficient reports written (online identification, `identification.enabled`).
    pub coefficients: u64,
    /// Statistics messages written (per vehicle and instance).
    pub stats: u64,
    /// Messages written in all.
    pub written: u64,
    /// Vehicles (fleet/vehicle) that had telemetry.
    pub vehicles: u64,
    /// Vehicles whose pipeline could not be built (`fleet/vehicle: why`); their telemetry is
    /// copied, but they get no estimates.
    pub unusable: Vec<String>,
    /// What the read of the source saw (truncation, foreign and undecodable messages).
    pub source: LogSummary,
    /// Where the time went.
    pub timings: ReplayTimings,
}

impl ReplayReport {
    /// Telemetry messages per second of wall time.
    pub fn messages_per_second(&self) -> f64 {
        self.telemetry as f64 / self.timings.wall.as_secs_f64().max(1e-9)
    }
}

/// Input records per block handed to the workers and merged by the writer.
const BLOCK_RECORDS: usize = 8192;
/// Blocks in flight per channel.
const BLOCKS_IN_FLIGHT: usize = 4;
/// Index of the outputs written after the last input record (final statistics).
const END_INDEX: u64 = u64::MAX;

/// Re-runs the estimator of `settings` on `source` and writes `output`. `progress` is called
/// from the writer thread with the log time written so far (ns).
pub fn replay(
    source: &ReplaySource,
    output: &Path,
    settings: &ReplaySettings,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<ReplayReport, ReplayError> {
    let start = Instant::now();
    let mut config = settings.config.clone();
    // The replay always writes a log: what live logs (innovations) follows `log.innovations`.
    config.log.enabled = true;
    let config = &config;
    config.validate()?;
    if same_file(source.path(), output) {
        return Err(ReplayError::SameFile(output.to_path_buf()));
    }
    let pipeline = pipeline_config(config)?;
    let threads = if settings.threads > 0 {
        settings.threads
    } else {
        std::thread::available_parallelism().map_or(2, |n| n.get())
    };
    let mut log = McapLog::create(
        output,
        LogOptions {
            chunk_size_bytes: config.log.chunk_size_kib * 1024,
            zstd_level: config.log.zstd_level,
        },
    )
    .map_err(|source| ReplayError::Write {
        path: output.to_path_buf(),
        source,
    })?;
    let write_err = |source| ReplayError::Write {
        path: output.to_path_buf(),
        source,
    };
    for (name, map) in output_metadata(source, config) {
        log.write_metadata(&name, map).map_err(write_err)?;
    }
    let instance = Id::new(config.instance.as_str()).expect("validated");
    let period_ns = (config.stats_period_s * 1e9).round().max(1.0) as u64;
    let idle_ns = (config.idle_timeout_s * 1e9).round().max(1.0) as u64;

    let mut report = ReplayReport::default();
    let outcome =
        std::thread::scope(|scope| -> Result<LogSummary, ReplayError> {
            let mut to_workers = Vec::with_capacity(threads);
            let mut from_workers = Vec::with_capacity(threads);
            let mut worker_handles = Vec::with_capacity(threads);
            for index in 0..threads {
                let (tx, rx) = sync_channel::<Vec<Job>>(BLOCKS_IN_FLIGHT);
                let (out_tx, out_rx) = sync_channel::<Block>(BLOCKS_IN_FLIGHT);
                let worker = Worker {
                    config,
                    pipeline: pipeline.clone(),
                    descriptions: DescriptionCache::default(),
                    vehicles: HashMap::new(),
                    period_ns,
                    idle_ns,
                    unusable: Vec::new(),
                    busy: Duration::ZERO,
                    scratch: Vec::with_capacity(1024),
                    outputs: Vec::new(),
                    neural_batch: pipeline
                        .models
                        .contains(&ModelKind::Neural)
                        .then(NeuralBatch::default),
                };
                let handle = std::thread::Builder::new()
                    .name(format!("shoal-replay-{index}"))
                    .spawn_scoped(scope, move || worker.run(&rx, &out_tx))
                    .map_err(|e| ReplayError::Thread(e.to_string()))?;
                to_workers.push(tx);
                from_workers.push(out_rx);
                worker_handles.push(handle);
            }
            let (pass_tx, pass_rx) = sync_channel::<Block>(BLOCKS_IN_FLIGHT * threads);
            let writer = Writer {
                log,
                instance,
                period_ns,
                next_instance_stats_ns: None,
                instance_seq: 0,
                telemetry: 0,
                vehicles: 0,
                vehicle_counters: HashMap::new(),
                fleets: Vec::new(),
                counts: WriteCounts::default(),
                busy: Duration::ZERO,
                progress,
            };
            let writer_handle = std::thread::Builder::new()
                .name("shoal-replay-writer".into())
                .spawn_scoped(scope, move || writer.run(&pass_rx, &from_workers))
                .map_err(|e| ReplayError::Thread(e.to_string()))?;

            let mut feeder = Feeder {
                to_workers,
                pass_tx,
                jobs: (0..threads).map(|_| Vec::new()).collect(),
                pass: Block::default(),
                in_block: 0,
                index: 0,
                scratch: Vec::with_capacity(1024),
                topics: HashMap::new(),
                copied: 0,
                replaced: 0,
                blocked: Duration::ZERO,
                failed: false,
            };
            let read_start = Instant::now();
            let read_cpu = thread_cpu();
            let summary = shoal_protocol::read_log_bytes(&source.bytes, |r| feeder.push(r))
                .map_err(|()| ReadError::NotMcap {
                    path: source.path.display().to_string(),
                });
            feeder.flush();
            let read_busy = read_start.elapsed().saturating_sub(feeder.blocked);
            report.timings.read_cpu = thread_cpu().saturating_sub(read_cpu);
            report.copied = feeder.copied;
            report.replaced = feeder.replaced;
            drop(feeder); // closes the channels: the workers finish, then the writer

            for handle in worker_handles {
                let w = handle
                    .join()
                    .map_err(|_| ReplayError::Thread("pipeline thread".into()))?;
                report.timings.pipelines.push(w.busy);
                report.timings.pipelines_cpu.push(w.cpu);
                report.vehicles += w.vehicles;
                report.unusable.extend(w.unusable);
            }
            let w = writer_handle
                .join()
                .map_err(|_| ReplayError::Thread("writer thread".into()))?;
            report.timings.read = read_busy;
            report.timings.write = w.busy;
            report.timings.write_cpu = w.cpu;
            let counts = w.result.map_err(write_err)?;
            report.telemetry = counts.telemetry;
            report.estimates = counts.estimates;
            report.innovations = counts.innovations;
            report.coefficients = counts.coefficients;
            report.stats = counts.stats;
            report.written = counts.written;
            Ok(summary?)
        })?;
    report.source = outcome;
    report.unusable.sort();
    report.timings.wall = start.elapsed();
    Ok(report)
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// The output's metadata: the configuration in effect, what was replayed, and the source's
/// other records (e.g. `shoal.sim`) copied through. Nothing from the wall clock.
fn output_metadata(
    source: &ReplaySource,
    config: &ServiceConfig,
) -> BTreeMap<String, BTreeMap<String, String>> {
    let mut meta: BTreeMap<String, BTreeMap<String, String>> = source
        .metadata()
        .iter()
        .filter(|(name, _)| {
            !matches!(
                name.as_str(),
                CONFIG_METADATA | REPLAY_METADATA | "shoal.segment"
            )
        })
        .map(|(n, m)| (n.clone(), m.clone()))
        .collect();
    let version = env!("CARGO_PKG_VERSION").to_string();
    meta.insert(
        CONFIG_METADATA.into(),
        BTreeMap::from([
            ("toml".to_string(), config.to_toml()),
            ("version".to_string(), version.clone()),
            ("instance".to_string(), config.instance.clone()),
        ]),
    );
    let mut replay = BTreeMap::from([
        ("source".to_string(), source.path().display().to_string()),
        (
            "source_file".to_string(),
            source
                .path()
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        ),
        (
            "models".to_string(),
            config
                .estimates
                .models
                .iter()
                .map(|m| m.id())
                .collect::<Vec<_>>()
                .join(","),
        ),
        ("version".to_string(), version),
    ]);
    if let Some(source_config) = source
        .metadata()
        .get(CONFIG_METADATA)
        .and_then(|m| m.get("toml"))
    {
        replay.insert("source_config".to_string(), source_config.clone());
    }
    meta.insert(REPLAY_METADATA.into(), replay);
    meta.insert(
        "shoal.segment".into(),
        BTreeMap::from([("index".to_string(), "0".to_string())]),
    );
    meta
}

/// One telemetry message for a worker.
struct Job {
    index: u64,
    log_time_ns: u64,
    fleet: Id,
    vehicle: Id,
    telemetry: Telemetry,
}

/// What an output item is, for the writer's counters.
#[derive(Debug, Clone)]
enum ItemKind {
    /// A telemetry message; `new_vehicle` when it created the vehicle's pipeline.
    Telemetry {
        fleet: Arc<str>,
        new_vehicle: bool,
    },
    Estimate,
    Innovation,
    Coefficients,
    /// A vehicle's statistics, with the counters they carry.
    VehicleStats(PipelineCounters),
    Copied,
}

/// One message to write; its payload is `payloads[start..end]` of its block.
struct Item {
    index: u64,
    topic: Arc<str>,
    msg_path: &'static str,
    log_time_ns: u64,
    publish_time_ns: u64,
    start: usize,
    end: usize,
    kind: ItemKind,
}

/// Items in input order and their payloads, back to back.
#[derive(Default)]
struct Block {
    items: Vec<Item>,
    payloads: Vec<u8>,
}

impl Block {
    fn push(
        &mut self,
        index: u64,
        topic: Arc<str>,
        msg_path: &'static str,
        times: (u64, u64),
        payload: &[u8],
        kind: ItemKind,
    ) {
        let start = self.payloads.len();
        self.payloads.extend_from_slice(payload);
        self.items.push(Item {
            index,
            topic,
            msg_path,
            log_time_ns: times.0,
            publish_time_ns: times.1,
            start,
            end: self.payloads.len(),
            kind,
        });
    }
}

/// The reader side: routes each record as it is decoded.
struct Feeder {
    to_workers: Vec<SyncSender<Vec<Job>>>,
    pass_tx: SyncSender<Block>,
    jobs: Vec<Vec<Job>>,
    pass: Block,
    in_block: usize,
    index: u64,
    scratch: Vec<u8>,
    topics: HashMap<String, Arc<str>>,
    copied: u64,
    replaced: u64,
    blocked: Duration,
    failed: bool,
}

impl Feeder {
    fn push(&mut self, record: LogRecord) {
        let index = self.index;
        self.index += 1;
        let LogRecord {
            log_time_ns,
            publish_time_ns,
            fleet,
            entry,
        } = record;
        match entry {
            LogEntry::Telemetry { vehicle, telemetry } => {
                let w = shard_of(vehicle.as_str(), self.jobs.len());
                self.jobs[w].push(Job {
                    index,
                    log_time_ns,
                    fleet,
                    vehicle,
                    telemetry,
                });
            }
            LogEntry::Truth { vehicle, truth } => {
                let topic = self.topic(keys::truth(&fleet, &vehicle));
                self.copy(index, topic, (log_time_ns, publish_time_ns), &truth);
            }
            LogEntry::Reference { vehicle, path } => {
                let topic = self.topic(keys::reference(&fleet, &vehicle));
                self.copy(index, topic, (log_time_ns, publish_time_ns), &path);
            }
            LogEntry::Estimate { .. }
            | LogEntry::Innovation { .. }
            | LogEntry::Coefficients { .. }
            | LogEntry::VehicleStats { .. }
            | LogEntry::EstimatorStats { .. } => self.replaced += 1,
        }
        self.in_block += 1;
        if self.in_block >= BLOCK_RECORDS {
            self.flush();
        }
    }

    fn topic(&mut self, key: String) -> Arc<str> {
        if let Some(t) = self.topics.get(&key) {
            return t.clone();
        }
        let t: Arc<str> = key.as_str().into();
        self.topics.insert(key, t.clone());
        t
    }

    fn copy<M: Message>(&mut self, index: u64, topic: Arc<str>, times: (u64, u64), msg: &M) {
        // Decoded messages re-encode to their logged bytes (the codec is canonical).
        if encode_into(msg, &mut self.scratch).is_ok() {
            self.pass.push(
                index,
                topic,
                M::MSG_PATH,
                times,
                &self.scratch,
                ItemKind::Copied,
            );
            self.copied += 1;
        }
    }

    /// Hands the current block to the workers and the writer (every worker gets a batch,
    /// possibly empty, so that the writer can pair the blocks up).
    fn flush(&mut self) {
        if self.in_block == 0 || self.failed {
            return;
        }
        self.in_block = 0;
        let t = Instant::now();
        for (tx, jobs) in self.to_workers.iter().zip(&mut self.jobs) {
            let batch = std::mem::replace(jobs, Vec::with_capacity(BLOCK_RECORDS));
            self.failed |= tx.send(batch).is_err();
        }
        self.failed |= self.pass_tx.send(std::mem::take(&mut self.pass)).is_err();
        self.blocked += t.elapsed();
    }
}

/// One vehicle in a worker.
enum Slot {
    Running(Box<Vehicle>),
    /// The pipeline could not be built: telemetry copied, no estimates.
    Unusable {
        topics: [Arc<str>; 6],
    },
}

struct Vehicle {
    pipeline: VehiclePipeline,
    fleet: Arc<str>,
    telemetry_topics: [Arc<str>; 6],
    estimate_topics: Vec<Arc<str>>,
    innovation_topics: Vec<Arc<str>>,
    coefficients_topic: Arc<str>,
    stats_topic: Arc<str>,
    latency: LatencyHistogram,
    last_log_ns: u64,
    next_stats_ns: u64,
    stats_seq: u32,
    /// `vehicle{id=...}`, entered around the pipeline, as in the live worker.
    span: tracing::Span,
}

struct Worker<'a> {
    config: &'a ServiceConfig,
    /// The worker's own copy (its neural model's networks are shared, read-only).
    pipeline: PipelineConfig,
    descriptions: DescriptionCache,
    vehicles: HashMap<(Id, Id), Slot>,
    period_ns: u64,
    idle_ns: u64,
    unusable: Vec<String>,
    busy: Duration,
    scratch: Vec<u8>,
    outputs: Vec<PipelineOutput>,
    /// With a neural model: the buffers of batched prediction across vehicles.
    neural_batch: Option<NeuralBatch>,
}

/// Messages of a block whose neural predictions go in one batch, as in the live worker
/// (`service::NEURAL_BATCH_MAX`).
const NEURAL_BATCH: usize = 32;

/// What a worker reports when it is done.
struct WorkerReport {
    busy: Duration,
    cpu: Duration,
    vehicles: u64,
    unusable: Vec<String>,
}

fn kind_index(kind: TelemetryKind) -> usize {
    TelemetryKind::ALL
        .iter()
        .position(|k| *k == kind)
        .expect("ALL lists every kind")
}

fn telemetry_topics(fleet: &Id, vehicle: &Id) -> [Arc<str>; 6] {
    TelemetryKind::ALL.map(|k| keys::telemetry(fleet, vehicle, k).into())
}

impl Worker<'_> {
    fn run(mut self, rx: &Receiver<Vec<Job>>, tx: &SyncSender<Block>) -> WorkerReport {
        let cpu = thread_cpu();
        let mut vehicles = 0u64;
        while let Ok(jobs) = rx.recv() {
            let t = Instant::now();
            let mut block = Block {
                items: Vec::with_capacity(jobs.len() * 2),
                payloads: Vec::with_capacity(jobs.len() * 256),
            };
            if self.neural_batch.is_some() {
                let mut jobs = jobs.into_iter();
                let mut chunk = Vec::with_capacity(NEURAL_BATCH);
                loop {
                    chunk.extend(jobs.by_ref().take(NEURAL_BATCH));
                    if chunk.is_empty() {
                        break;
                    }
                    self.predict_ahead(&chunk);
                    for job in chunk.drain(..) {
                        vehicles += u64::from(self.handle(job, &mut block));
                    }
                }
            } else {
                for job in jobs {
                    vehicles += u64::from(self.handle(job, &mut block));
                }
            }
            self.busy += t.elapsed();
            if tx.send(block).is_err() {
                break;
            }
        }
        // Final statistics of every vehicle, as the live worker's last housekeeping.
        let t = Instant::now();
        let mut block = Block::default();
        let mut keys: Vec<(Id, Id)> = self.vehicles.keys().cloned().collect();
        keys.sort();
        for key in keys {
            if let Some(Slot::Running(v)) = self.vehicles.get_mut(&key) {
                let log_ns = v.last_log_ns;
                stats_item(v, END_INDEX, log_ns, &mut self.scratch, &mut block);
            }
        }
        self.busy += t.elapsed();
        let _ = tx.send(block);
        WorkerReport {
            busy: self.busy,
            cpu: thread_cpu().saturating_sub(cpu),
            vehicles,
            unusable: self.unusable,
        }
    }

    fn create(&mut self, fleet: &Id, vehicle: &Id, log_ns: u64) -> Slot {
        let pipeline = self
            .descriptions
            .get(&self.config.vehicles, vehicle.as_str())
            .map_err(|e| e.to_string())
            .and_then(|d| {
                VehiclePipeline::new(vehicle.clone(), d, &self.pipeline).map_err(|e| e.to_string())
            });
        let pipeline = match pipeline {
            Ok(p) => p,
            Err(why) => {
                warn!(vehicle = %vehicle, "vehicle not replayed: {why}");
                self.unusable.push(format!("{fleet}/{vehicle}: {why}"));
                return Slot::Unusable {
                    topics: telemetry_topics(fleet, vehicle),
                };
            }
        };
        let models = 0..pipeline.models().len();
        let estimate_topics = models
            .clone()
            .map(|i| keys::estimate(fleet, vehicle, pipeline.model_id(i)).into())
            .collect();
        let innovation_topics = models
            .map(|i| keys::innovation(fleet, vehicle, pipeline.model_id(i)).into())
            .collect();
        Slot::Running(Box::new(Vehicle {
            fleet: fleet.as_str().into(),
            telemetry_topics: telemetry_topics(fleet, vehicle),
            estimate_topics,
            innovation_topics,
            coefficients_topic: keys::coefficients(fleet, vehicle).into(),
            stats_topic: keys::vehicle_stats(fleet, vehicle).into(),
            latency: LatencyHistogram::default(),
            last_log_ns: log_ns,
            next_stats_ns: (log_ns / self.period_ns + 1) * self.period_ns,
            stats_seq: 0,
            span: tracing::info_span!("vehicle", id = %vehicle),
            pipeline,
        }))
    }

    /// One batched neural prediction for the vehicles `jobs` reach, ahead of their
    /// `handle` (`neural_batch_candidates`, `predict_neural_batch`: the same results as
    /// without it). A vehicle that `handle` will restart after its idle timeout is left
    /// out.
    fn predict_ahead(&mut self, jobs: &[Job]) {
        let (vehicles, idle_ns) = (&mut self.vehicles, self.idle_ns);
        // Each vehicle's stamp screen run ahead on a copy over its messages of the chunk: a
        // vehicle is batched only while every message up to its candidate is accepted as is.
        let mut screens: Vec<((Id, Id), StampScreen)> = Vec::new();
        let picked = neural_batch_candidates(
            jobs.iter()
                .map(|j| ((j.fleet.clone(), j.vehicle.clone()), Some(&j.telemetry))),
            |key, i, msg| match vehicles.get_mut(key) {
                Some(Slot::Running(v)) => {
                    let log_time_ns = jobs[i].log_time_ns;
                    if log_time_ns.saturating_sub(v.last_log_ns) >= idle_ns {
                        return None;
                    }
                    let screen = match screens.iter_mut().find(|(k, _)| k == key) {
                        Some((_, s)) => s,
                        None => {
                            screens.push((key.clone(), v.pipeline.screen_copy()));
                            &mut screens.last_mut().expect("pushed").1
                        }
                    };
                    if screen.check(msg, log_time_ns) != Screened::Accept {
                        return None;
                    }
                    Some(v.pipeline.neural_step(msg))
                }
                _ => None,
            },
        );
        if picked.len() < 2 {
            return;
        }
        let mut taken = Vec::with_capacity(picked.len());
        for (key, i) in picked {
            if let Some((key, Slot::Running(v))) = self.vehicles.remove_entry(&key) {
                taken.push((key, v, &jobs[i].telemetry));
            }
        }
        let mut due: Vec<(&mut VehiclePipeline, &Telemetry)> = taken
            .iter_mut()
            .map(|(_, v, msg)| (&mut v.pipeline, *msg))
            .collect();
        let buffers = self
            .neural_batch
            .as_mut()
            .expect("batching only with a neural model");
        predict_neural_batch(&mut due, buffers);
        drop(due);
        for (key, v, _) in taken {
            self.vehicles.insert(key, Slot::Running(v));
        }
    }

    /// Handles one telemetry message; true when it created the vehicle.
    fn handle(&mut self, job: Job, block: &mut Block) -> bool {
        let Job {
            index,
            log_time_ns,
            fleet,
            vehicle,
            telemetry,
        } = job;
        let key = (fleet, vehicle);
        let idle = match self.vehicles.get(&key) {
            Some(Slot::Running(v)) => log_time_ns.saturating_sub(v.last_log_ns) >= self.idle_ns,
            Some(Slot::Unusable { .. }) => false,
            None => true,
        };
        let mut new_vehicle = false;
        if idle {
            // A vehicle idle for idle_timeout_s is forgotten and starts afresh, as live.
            let slot = self.create(&key.0, &key.1, log_time_ns);
            new_vehicle = !self.vehicles.contains_key(&key);
            self.vehicles.insert(key.clone(), slot);
        }
        let kind = telemetry.kind();
        let stamp_ns = telemetry.stamp_ns();
        let times = (log_time_ns, stamp_ns);
        let slot = self.vehicles.get_mut(&key).expect("inserted above");
        let _ = telemetry.encode_into(&mut self.scratch);
        let v = match slot {
            Slot::Unusable { topics } => {
                let topic = topics[kind_index(kind)].clone();
                block.push(
                    index,
                    topic,
                    Telemetry::msg_path(kind),
                    times,
                    &self.scratch,
                    ItemKind::Telemetry {
                        fleet: key.0.as_str().into(),
                        new_vehicle,
                    },
                );
                return new_vehicle;
            }
            Slot::Running(v) => v,
        };
        block.push(
            index,
            v.telemetry_topics[kind_index(kind)].clone(),
            Telemetry::msg_path(kind),
            times,
            &self.scratch,
            ItemKind::Telemetry {
                fleet: v.fleet.clone(),
                new_vehicle,
            },
        );
        v.last_log_ns = log_time_ns;
        self.outputs.clear();
        v.span.in_scope(|| {
            let verdict = v.pipeline.screen(&telemetry, log_time_ns);
            v.pipeline
                .handle_screened(verdict, &telemetry, &mut self.outputs);
        });
        // Outputs are logged after their trigger: its log time + 1 ns.
        let out_log_ns = log_time_ns.saturating_add(1);
        for out in self.outputs.drain(..) {
            // One arm per output, each written to its documented key (as the live worker).
            match out {
                PipelineOutput::Estimate {
                    model,
                    estimate,
                    trigger_stamp_ns,
                } => {
                    if encode_into(&*estimate, &mut self.scratch).is_err() {
                        continue;
                    }
                    // The live rule, with the log time in place of the wall clock.
                    v.latency.record(estimate_latency_ns(
                        out_log_ns,
                        trigger_stamp_ns,
                        log_time_ns,
                    ));
                    block.push(
                        index,
                        v.estimate_topics[model].clone(),
                        shoal_protocol::Estimate::MSG_PATH,
                        (out_log_ns, estimate.header.stamp.as_ns()),
                        &self.scratch,
                        ItemKind::Estimate,
                    );
                }
                // Live logs innovations at their trigger's receive time.
                PipelineOutput::Innovation { model, innovation } => {
                    if encode_into(&innovation, &mut self.scratch).is_err() {
                        continue;
                    }
                    block.push(
                        index,
                        v.innovation_topics[model].clone(),
                        shoal_protocol::Innovation::MSG_PATH,
                        (log_time_ns, innovation.header.stamp.as_ns()),
                        &self.scratch,
                        ItemKind::Innovation,
                    );
                }
                PipelineOutput::Coefficients { coefficients, .. } => {
                    if encode_into(&coefficients, &mut self.scratch).is_err() {
                        continue;
                    }
                    block.push(
                        index,
                        v.coefficients_topic.clone(),
                        shoal_protocol::Coefficients::MSG_PATH,
                        (out_log_ns, coefficients.header.stamp.as_ns()),
                        &self.scratch,
                        ItemKind::Coefficients,
                    );
                }
            }
        }
        if log_time_ns >= v.next_stats_ns {
            v.next_stats_ns = (log_time_ns / self.period_ns + 1) * self.period_ns;
            stats_item(v, index, out_log_ns, &mut self.scratch, block);
        }
        new_vehicle
    }
}

/// The vehicle's `VehicleStatistics` (as the live worker's housekeeping publishes them).
fn stats_item(v: &mut Vehicle, index: u64, log_ns: u64, scratch: &mut Vec<u8>, block: &mut Block) {
    let c = v.pipeline.counters();
    let msg = VehicleStatistics {
        header: MsgHeader::new(log_ns, v.stats_seq),
        messages: c.messages,
        accepted: c.accepted,
        gated: c.gated,
        invalid: c.invalid,
        late_dropped: c.late_dropped,
        late_applied: c.late_applied,
        latency_p50_ms: v.latency.quantile_ms(0.5),
        latency_p99_ms: v.latency.quantile_ms(0.99),
        rejected_stamp: c.rejected_stamp,
        duplicates: c.duplicates,
        clock_resets: c.clock_resets,
    };
    v.stats_seq = v.stats_seq.wrapping_add(1);
    if encode_into(&msg, scratch).is_ok() {
        block.push(
            index,
            v.stats_topic.clone(),
            VehicleStatistics::MSG_PATH,
            (log_ns, log_ns),
            scratch,
            ItemKind::VehicleStats(c),
        );
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct WriteCounts {
    telemetry: u64,
    estimates: u64,
    innovations: u64,
    coefficients: u64,
    stats: u64,
    written: u64,
}

struct Writer<'a> {
    log: McapLog<std::io::BufWriter<std::fs::File>>,
    instance: Id,
    period_ns: u64,
    next_instance_stats_ns: Option<u64>,
    instance_seq: u32,
    telemetry: u64,
    vehicles: u64,
    /// The latest counters of each vehicle's statistics topic: the instance statistics
    /// sum them.
    vehicle_counters: HashMap<Arc<str>, PipelineCounters>,
    /// Fleets seen, in order of appearance, with their instance-statistics topic.
    fleets: Vec<(Arc<str>, Arc<str>)>,
    counts: WriteCounts,
    busy: Duration,
    progress: &'a (dyn Fn(u64) + Sync),
}

struct WriterReport {
    busy: Duration,
    cpu: Duration,
    result: Result<WriteCounts, LogError>,
}

impl Writer<'_> {
    fn run(mut self, pass: &Receiver<Block>, workers: &[Receiver<Block>]) -> WriterReport {
        let cpu = thread_cpu();
        let result = self.write_all(pass, workers);
        let t = Instant::now();
        let result = result.and_then(|counts| self.log.finish().map(|()| counts));
        WriterReport {
            busy: self.busy + t.elapsed(),
            cpu: thread_cpu().saturating_sub(cpu),
            result,
        }
    }

    fn write_all(
        &mut self,
        pass: &Receiver<Block>,
        workers: &[Receiver<Block>],
    ) -> Result<WriteCounts, LogError> {
        let mut last_log_ns = 0;
        while let Ok(copied) = pass.recv() {
            let mut blocks = vec![copied];
            for rx in workers {
                // Every worker answers every block; a missing one means it panicked.
                let Ok(b) = rx.recv() else {
                    return Ok(self.counts);
                };
                blocks.push(b);
            }
            let t = Instant::now();
            self.merge_write(&blocks, &mut last_log_ns)?;
            (self.progress)(last_log_ns);
            self.busy += t.elapsed();
        }
        // The workers' final statistics, in key order (independent of the partition).
        let finals: Vec<Block> = workers.iter().filter_map(|rx| rx.recv().ok()).collect();
        let t = Instant::now();
        let mut order: Vec<(usize, usize)> = finals
            .iter()
            .enumerate()
            .flat_map(|(b, block)| (0..block.items.len()).map(move |i| (b, i)))
            .collect();
        order.sort_by(|a, b| {
            finals[a.0].items[a.1]
                .topic
                .cmp(&finals[b.0].items[b.1].topic)
        });
        for (b, i) in order {
            self.write_item(&finals[b], i, &mut last_log_ns)?;
        }
        let end_ns = last_log_ns;
        self.instance_stats(end_ns)?;
        self.busy += t.elapsed();
        Ok(self.counts)
    }

    /// Writes the blocks' items merged by input index (each block is in index order, and
    /// one index's items all come from one block).
    fn merge_write(&mut self, blocks: &[Block], last_log_ns: &mut u64) -> Result<(), LogError> {
        let mut heads = vec![0usize; blocks.len()];
        loop {
            let mut best: Option<(usize, u64)> = None;
            for (b, block) in blocks.iter().enumerate() {
                if let Some(item) = block.items.get(heads[b])
                    && best.is_none_or(|(_, ix)| item.index < ix)
                {
                    best = Some((b, item.index));
                }
            }
            let Some((b, index)) = best else {
                return Ok(());
            };
            // All items of this index, in order.
            while blocks[b]
                .items
                .get(heads[b])
                .is_some_and(|i| i.index == index)
            {
                self.write_item(&blocks[b], heads[b], last_log_ns)?;
                heads[b] += 1;
            }
        }
    }

    fn write_item(
        &mut self,
        block: &Block,
        i: usize,
        last_log_ns: &mut u64,
    ) -> Result<(), LogError> {
        let item = &block.items[i];
        self.log.write_payload(
            &item.topic,
            item.msg_path,
            item.log_time_ns,
            item.publish_time_ns,
            &block.payloads[item.start..item.end],
        )?;
        self.counts.written += 1;
        *last_log_ns = (*last_log_ns).max(item.log_time_ns);
        match &item.kind {
            ItemKind::Telemetry { fleet, new_vehicle } => {
                self.counts.telemetry += 1;
                self.telemetry += 1;
                self.vehicles += u64::from(*new_vehicle);
                if !self.fleets.iter().any(|(f, _)| f == fleet) {
                    let id = Id::new(fleet.as_ref()).expect("parsed from a key");
                    let topic = keys::estimator_stats(&id, &self.instance).into();
                    self.fleets.push((fleet.clone(), topic));
                }
                let log_ns = item.log_time_ns;
                let next = *self
                    .next_instance_stats_ns
                    .get_or_insert((log_ns / self.period_ns + 1) * self.period_ns);
                if log_ns >= next {
                    self.next_instance_stats_ns =
                        Some((log_ns / self.period_ns + 1) * self.period_ns);
                    self.instance_stats(log_ns.saturating_add(1))?;
                }
            }
            ItemKind::Estimate => self.counts.estimates += 1,
            ItemKind::Innovation => self.counts.innovations += 1,
            ItemKind::Coefficients => self.counts.coefficients += 1,
            ItemKind::VehicleStats(counters) => {
                self.counts.stats += 1;
                self.vehicle_counters.insert(item.topic.clone(), *counters);
            }
            ItemKind::Copied => {}
        }
        Ok(())
    }

    /// The instance's `EstimatorStatistics` on each fleet's key (as the live statistics
    /// thread publishes them): every message decoded, none rejected or dropped by a queue;
    /// the stamp screen's and the filters' drops summed over the vehicles' statistics.
    fn instance_stats(&mut self, log_ns: u64) -> Result<(), LogError> {
        let mut total = PipelineCounters::default();
        for c in self.vehicle_counters.values() {
            total.add(c);
        }
        let msg = EstimatorStatistics {
            header: MsgHeader::new(log_ns, self.instance_seq),
            instance: self.instance.to_string(),
            vehicles: self.vehicles as u32,
            received: self.telemetry,
            decoded: self.telemetry,
            dropped_late: total.late_dropped,
            rejected_stamp: total.rejected_stamp,
            dropped_duplicate: total.duplicates,
            clock_resets: total.clock_resets,
            ..Default::default()
        };
        self.instance_seq = self.instance_seq.wrapping_add(1);
        for (_, topic) in &self.fleets {
            self.log.write(topic, log_ns, log_ns, &msg)?;
            self.counts.written += 1;
            self.counts.stats += 1;
        }
        Ok(())
    }
}
