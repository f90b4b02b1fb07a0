//! The live fleet estimator: Zenoh ingest, sharded workers, publication, statistics.
//!
//! ```text
//! Zenoh subscriber callback (telemetry of the fleet, by wildcard)
//!   -> key parsed, ownership checked, shard = FNV(vehicle) % workers
//!   -> bounded queue of that worker (overflow policy: block = back-pressure, or drop + count)
//! worker thread (owns its vehicles' pipelines; no lock shared with other workers)
//!   -> decode (rejects counted by reason) -> log the original bytes
//!   -> VehiclePipeline::handle -> estimates put on .../estimate/<model> (Block) and logged
//! statistics thread: instance counters every stats_period_s on .../estimators/<id>/stats
//! queryable .../vehicles/*/state: routed to the owning worker, answered with every model's
//!   current estimate
//! liveliness token .../estimators/<id>/alive: announces the instance
//! every per-vehicle key it sends or receives is declared (module `routes`: cached routes)
//! ```

mod ingest;
mod instance_stats;
mod sinks;
mod worker;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use shoal_protocol::Id;
use shoal_protocol::keys;
use tracing::{debug, info};
use zenoh::query::Query;

use crate::admission::Admission;
use crate::config::{ConfigError, ServiceConfig};
use crate::logger::{LogReport, LogSender, Logger, LoggerError};
use crate::ownership::OwnershipPolicy;
use crate::pipeline::{ModelKind, PipelineConfig};
use crate::routes::{Declarations, DeclaredInputs};
use crate::stats::{IngestCounters, LatencyHistogram, StatsSnapshot, WorkerCounters};
use ingest::{Ingest, declare_ingest};
use instance_stats::{StatsSources, spawn_statistics};
use worker::{Arrival, WorkerContext, spawn_workers};

/// Why the service could not start or stop cleanly.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A Zenoh declaration failed.
    #[error("zenoh: {what}: {message}")]
    Zenoh {
        /// What was being declared.
        what: String,
        /// Zenoh's error text.
        message: String,
    },
    /// The MCAP logger failed.
    #[error(transparent)]
    Log(#[from] LoggerError),
    /// A worker thread could not be started or panicked.
    #[error("worker thread: {0}")]
    Worker(String),
    /// Another live instance holds this instance id in this fleet (its liveliness token).
    #[error(
        "another estimator instance {instance:?} is live in fleet {fleet:?} (its token {token} answers): give this one another --instance"
    )]
    DuplicateInstance {
        /// The fleet.
        fleet: String,
        /// The instance id.
        instance: String,
        /// The liveliness key that answered.
        token: String,
    },
    /// The neural model's weights could not be loaded.
    #[error("neural.model {path}: {source}")]
    Neural {
        /// The weights file.
        path: PathBuf,
        /// Why.
        #[source]
        source: shoal_neural::NeuralError,
    },
}

/// The per-vehicle pipeline settings a service configuration describes (loads the neural
/// network when configured). Replay uses the same function, so it runs what live ran.
pub fn pipeline_config(config: &ServiceConfig) -> Result<PipelineConfig, ServiceError> {
    let neural = match (
        &config.neural.model,
        config.estimates.models.contains(&ModelKind::Neural),
    ) {
        (Some(path), true) => Some(
            shoal_neural::NeuralModel::load_with_config(
                path,
                &shoal_neural::NeuralConfig {
                    precision: config.neural.precision,
                    ..shoal_neural::NeuralConfig::default()
                },
            )
            .map_err(|source| ServiceError::Neural {
                path: path.clone(),
                source,
            })?,
        ),
        _ => None,
    };
    Ok(PipelineConfig {
        models: config.estimates.models.clone(),
        rate_hz: config.estimates.rate_hz,
        filter: config.filter.clone(),
        kinematic: config.kinematic.clone(),
        dynamic: config.dynamic.clone(),
        neural,
        innovations: config.log.enabled && config.log.innovations,
        identification: config.identification.clone(),
        stamps: config.stamps.clone(),
    })
}

/// How long a starting instance waits for another holder of its liveliness token to answer.
const DUPLICATE_INSTANCE_TIMEOUT: Duration = Duration::from_millis(500);

/// Refuses to start when a live instance of the same fleet already holds this instance's
/// liveliness token: two instances with one id would publish statistics on one key and,
/// with one log directory, write one file.
async fn refuse_duplicate_instance(
    session: &zenoh::Session,
    fleet: &Id,
    instance: &Id,
) -> Result<(), ServiceError> {
    let token = keys::estimator_alive(fleet, instance);
    let replies = session
        .liveliness()
        .get(&token)
        .timeout(DUPLICATE_INSTANCE_TIMEOUT)
        .await
        .map_err(zerr("liveliness query"))?;
    while let Ok(reply) = replies.recv_async().await {
        if reply.result().is_ok() {
            return Err(ServiceError::DuplicateInstance {
                fleet: fleet.to_string(),
                instance: instance.to_string(),
                token,
            });
        }
    }
    Ok(())
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> ServiceError {
    let what = what.into();
    move |e| ServiceError::Zenoh {
        what,
        message: crate::config::readable_zenoh_error(&e.to_string()),
    }
}

/// Nanoseconds since the Unix epoch.
pub fn wall_clock_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Nanoseconds of a monotonic clock since its first reading in this process: what
/// idleness is measured on live (the wall clock can step).
fn monotonic_ns() -> u64 {
    static EPOCH: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    EPOCH
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_nanos() as u64
}

enum WorkItem {
    Telemetry(Arrival),
    Query(Query),
    Stop,
}

/// A worker's end of the ingest: its queue and what it shares with the statistics.
struct Shard {
    tx: SyncSender<WorkItem>,
    counters: Arc<WorkerCounters>,
    latency: Arc<Mutex<LatencyHistogram>>,
}

/// The MCAP logger of a service, when logging is on; every file starts with the
/// configuration (`shoal.config`), so that a replay runs what this run ran.
fn open_log(config: &ServiceConfig) -> Result<Option<Logger>, ServiceError> {
    if !config.log.enabled {
        return Ok(None);
    }
    let meta = BTreeMap::from([(
        "shoal.config".to_string(),
        BTreeMap::from([
            ("toml".to_string(), config.to_toml()),
            ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            ("instance".to_string(), config.instance.clone()),
        ]),
    )]);
    Ok(Some(Logger::start(&config.log, meta)?))
}

/// What a stopped service reports.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceReport {
    /// Final counters.
    pub stats: StatsSnapshot,
    /// Latency from measurement (or receive) to estimate publication, all vehicles.
    pub latency: LatencyHistogram,
    /// MCAP files written.
    pub log: Option<LogReport>,
}

/// A running fleet estimator.
pub struct EstimatorService {
    config: Arc<ServiceConfig>,
    ingest: Arc<IngestCounters>,
    shards: Arc<Vec<Shard>>,
    admission: Arc<Admission>,
    declarations: Arc<Declarations>,
    workers: Vec<JoinHandle<()>>,
    stats_thread: Option<JoinHandle<()>>,
    stop_stats: Arc<AtomicBool>,
    logger: Option<Logger>,
    log_sender: Option<LogSender>,
    session: zenoh::Session,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    queryable: Option<zenoh::query::Queryable<()>>,
    token: Option<zenoh::liveliness::LivelinessToken>,
}

impl std::fmt::Debug for EstimatorService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EstimatorService")
            .field("fleet", &self.config.fleet)
            .field("instance", &self.config.instance)
            .field("workers", &self.workers.len())
            .finish()
    }
}

impl EstimatorService {
    /// Validates `config`, opens the log, starts the workers and declares the subscribers,
    /// the state queryable and the liveliness token on `session`.
    pub async fn start(
        session: zenoh::Session,
        config: ServiceConfig,
        ownership: Arc<dyn OwnershipPolicy>,
    ) -> Result<Self, ServiceError> {
        config.validate()?;
        config.check_descriptions()?;
        let config = Arc::new(config);
        let fleet = Id::new(config.fleet.as_str()).expect("validated");
        let instance = Id::new(config.instance.as_str()).expect("validated");
        refuse_duplicate_instance(&session, &fleet, &instance).await?;

        let logger = open_log(&config)?;
        let log_sender = logger.as_ref().map(Logger::sender);

        let pipeline_config = pipeline_config(&config)?;
        let declarations = Arc::new(Declarations::new(
            session.clone(),
            config.zenoh.max_key_declarations,
        ));
        let inputs = Arc::new(DeclaredInputs::new(declarations.clone(), fleet.clone()));
        let admission = Arc::new(Admission::new(config.max_vehicles()));
        let (shards, workers) = spawn_workers(&WorkerContext {
            fleet: &fleet,
            config: &config,
            pipeline_config: &pipeline_config,
            session: &session,
            declarations: &declarations,
            inputs: &inputs,
            admission: &admission,
            log: log_sender.as_ref(),
        })?;
        let n = workers.len();
        let shards = Arc::new(shards);
        let ingest = Arc::new(IngestCounters::default());
        let Ingest {
            subscribers,
            queryable,
        } = declare_ingest(
            &session,
            &config,
            &fleet,
            &shards,
            &ingest,
            &ownership,
            log_sender.as_ref(),
            &inputs,
        )
        .await?;
        let token = session
            .liveliness()
            .declare_token(keys::estimator_alive(&fleet, &instance))
            .await
            .map_err(zerr("liveliness token"))?;
        let stop_stats = Arc::new(AtomicBool::new(false));
        let stats_thread = spawn_statistics(
            &session,
            &config,
            &fleet,
            &instance,
            StatsSources {
                ingest: ingest.clone(),
                shards: shards.clone(),
                log: log_sender.clone(),
                admission: admission.clone(),
                declarations: declarations.clone(),
            },
            stop_stats.clone(),
        )
        .await?;
        info!(
            fleet = %fleet,
            instance = %instance,
            workers = n,
            models = ?config.estimates.models,
            log = ?logger.as_ref().map(|l| l.first_file().to_path_buf()),
            "estimator running"
        );
        Ok(Self {
            config,
            ingest,
            shards,
            admission,
            declarations,
            workers,
            stats_thread: Some(stats_thread),
            stop_stats,
            logger,
            log_sender,
            session,
            subscribers,
            queryable: Some(queryable),
            token: Some(token),
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &ServiceConfig {
        &self.config
    }

    /// The first MCAP file, when logging.
    pub fn log_file(&self) -> Option<PathBuf> {
        self.logger.as_ref().map(|l| l.first_file().to_path_buf())
    }

    /// Current counters.
    pub fn stats(&self) -> StatsSnapshot {
        snapshot(
            &self.ingest,
            &self.shards,
            self.log_sender.as_ref(),
            &self.admission,
            &self.declarations,
        )
    }

    /// Latency histogram so far, all workers.
    pub fn latency(&self) -> LatencyHistogram {
        let mut h = LatencyHistogram::default();
        for s in self.shards.iter() {
            h.merge(&s.latency.lock().expect("worker never panics holding it"));
        }
        h
    }

    /// The latency histogram since the last reset or take, and a reset, under each
    /// worker's lock (no sample is lost between the two): for latency over time windows.
    pub fn take_latency(&self) -> LatencyHistogram {
        let mut h = LatencyHistogram::default();
        for s in self.shards.iter() {
            h.merge(&std::mem::take(
                &mut *s.latency.lock().expect("worker never panics holding it"),
            ));
        }
        h
    }

    /// Resets the latency histograms (e.g. after a warm-up).
    pub fn reset_latency(&self) {
        self.take_latency();
    }

    /// Stops ingest, lets every worker finish its queue, finishes the MCAP file.
    pub async fn shutdown(mut self) -> Result<ServiceReport, ServiceError> {
        for sub in self.subscribers.drain(..) {
            sub.undeclare()
                .await
                .map_err(zerr("undeclare subscriber"))?;
        }
        if let Some(q) = self.queryable.take() {
            q.undeclare().await.map_err(zerr("undeclare queryable"))?;
        }
        if let Some(t) = self.token.take() {
            t.undeclare().await.map_err(zerr("undeclare token"))?;
        }
        for shard in self.shards.iter() {
            // Behind everything already queued: the queue drains first.
            let _ = shard.tx.send(WorkItem::Stop);
        }
        let workers = std::mem::take(&mut self.workers);
        let mut panicked = false;
        for w in workers {
            panicked |= w.join().is_err();
        }
        self.stop_stats.store(true, Ordering::Relaxed);
        if let Some(t) = self.stats_thread.take() {
            panicked |= t.join().is_err();
        }
        let mut stats = self.stats();
        let latency = self.latency();
        self.log_sender = None;
        let log = match self.logger.take() {
            Some(l) => Some(l.finish()?),
            None => None,
        };
        // Every producer has stopped, but the logger was still writing its queue when the
        // snapshot was taken: the written count is only final now.
        if let Some(l) = &log {
            stats.logged = l.messages;
        }
        if panicked {
            return Err(ServiceError::Worker("a worker thread panicked".into()));
        }
        debug!(session = %self.session.zid(), "estimator stopped");
        Ok(ServiceReport {
            stats,
            latency,
            log,
        })
    }
}

fn snapshot(
    ingest: &IngestCounters,
    shards: &[Shard],
    log: Option<&LogSender>,
    admission: &Admission,
    declarations: &Declarations,
) -> StatsSnapshot {
    let r = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    let mut s = StatsSnapshot {
        received: r(&ingest.received),
        rejected_key: r(&ingest.rejected_key),
        dropped_overflow: r(&ingest.dropped_overflow),
        queue_full_waits: r(&ingest.queue_full_waits),
        dropped_refused: admission.refused(),
        undeclared_keys: declarations.undeclared(),
        ..Default::default()
    };
    for shard in shards {
        let c = &shard.counters;
        s.vehicles += r(&c.vehicles);
        s.decoded += r(&c.decoded);
        s.rejected_truncated += r(&c.rejected_truncated);
        s.rejected_encapsulation += r(&c.rejected_encapsulation);
        s.rejected_oversize += r(&c.rejected_oversize);
        s.rejected_non_finite += r(&c.rejected_non_finite);
        s.rejected_invalid += r(&c.rejected_invalid);
        s.dropped_late += r(&c.dropped_late);
        s.rejected_stamp += r(&c.rejected_stamp);
        s.dropped_duplicate += r(&c.dropped_duplicate);
        s.clock_resets += r(&c.clock_resets);
        s.estimates += r(&c.estimates);
        s.unusable_vehicle_messages += r(&c.unusable_vehicle_messages);
        s.queue_depth += c.queue_depth.load(Ordering::Relaxed).max(0) as u64;
    }
    if let Some(log) = log {
        s.logged = r(&log.counters().written);
        s.log_lost = r(&log.counters().lost);
        s.log_errors = s.log_lost;
    }
    s
}
