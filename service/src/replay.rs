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

mod feeder;
mod worker;
mod writer;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::{Duration, Instant};

use shoal_protocol::keys;
use shoal_protocol::{
    EstimatorStatistics, Id, LogEntry, LogError, LogOptions, LogRecord, LogSummary, McapLog,
    Message, MsgHeader, ReadError, Telemetry, TelemetryKind, encode_into, shard_of,
};

use crate::config::{ConfigError, ServiceConfig};
use crate::fleet::{Fleet, FleetRules, OutputClock, Statistics};
use crate::pipeline::{PipelineCounters, VehiclePipeline};
use crate::service::{ServiceError, pipeline_config};
use feeder::Feeder;
use worker::{ReplaySink, Worker};
use writer::{WriteCounts, Writer};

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
                let rules = FleetRules {
                    idle_ns,
                    statistics: Statistics::LogGrid { period_ns },
                    output_clock: OutputClock::AfterTrigger,
                };
                let worker = Worker {
                    fleet: Fleet::new(rules, config.vehicles.clone(), pipeline.clone(), None),
                    sink: ReplaySink::default(),
                    busy: Duration::ZERO,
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
