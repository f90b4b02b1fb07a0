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

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{
    Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError, sync_channel,
};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use shoal_protocol::keys::{self, ParsedKey, VehicleStream};
use shoal_protocol::{
    EstimatorStatistics, Id, Message, MsgHeader, Telemetry, TelemetryKind, VehicleStatistics,
    encode, shard_of,
};
use tracing::{debug, info, warn};
use zenoh::Wait;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::sample::Sample;

use crate::admission::Admission;
use crate::config::{ConfigError, DescriptionCache, OverflowPolicy, ServiceConfig};
use crate::logger::{LogBatcher, LogItem, LogReport, LogSender, Logger, LoggerError, TopicId};
use crate::ownership::OwnershipPolicy;
use crate::pipeline::{
    ModelKind, NeuralBatch, PipelineConfig, PipelineCounters, PipelineOutput, VehiclePipeline,
    neural_batch_candidates, predict_neural_batch,
};
use crate::routes::{Declarations, DeclaredInputs, Input};
use crate::screen::Screened;
use crate::stats::{
    IngestCounters, LatencyHistogram, StatsSnapshot, WorkerCounters, estimate_latency_ns,
};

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

enum WorkItem {
    Telemetry(Arrival),
    Query(Query),
    Stop,
}

struct Shard {
    tx: SyncSender<WorkItem>,
    counters: Arc<WorkerCounters>,
    latency: Arc<Mutex<LatencyHistogram>>,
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

        let logger = if config.log.enabled {
            let mut meta = BTreeMap::new();
            meta.insert(
                "shoal.config".to_string(),
                BTreeMap::from([
                    ("toml".to_string(), config.to_toml()),
                    ("version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
                    ("instance".to_string(), config.instance.clone()),
                ]),
            );
            Some(Logger::start(&config.log, meta)?)
        } else {
            None
        };
        let log_sender = logger.as_ref().map(Logger::sender);

        let pipeline_config = pipeline_config(&config)?;
        let declarations = Arc::new(Declarations::new(
            session.clone(),
            config.zenoh.max_key_declarations,
        ));
        let inputs = Arc::new(DeclaredInputs::new(declarations.clone(), fleet.clone()));
        let admission = Arc::new(Admission::new(config.max_vehicles()));
        let n = config.worker_count();
        let mut shards = Vec::with_capacity(n);
        let mut workers = Vec::with_capacity(n);
        for index in 0..n {
            let (tx, rx) = sync_channel(config.queue_capacity);
            let counters = Arc::new(WorkerCounters::default());
            let latency = Arc::new(Mutex::new(LatencyHistogram::default()));
            let worker = Worker {
                index,
                fleet: fleet.clone(),
                config: config.clone(),
                pipeline_config: pipeline_config.clone(),
                session: session.clone(),
                declarations: declarations.clone(),
                inputs: inputs.clone(),
                admission: admission.clone(),
                counters: counters.clone(),
                latency: latency.clone(),
                log: log_sender.as_ref().map(LogSender::batcher),
                vehicles: HashMap::default(),
                descriptions: DescriptionCache::default(),
                evicted: PipelineCounters::default(),
                neural_batch: pipeline_config
                    .models
                    .contains(&ModelKind::Neural)
                    .then(NeuralBatch::default),
            };
            let handle = std::thread::Builder::new()
                .name(format!("shoal-worker-{index}"))
                .spawn(move || worker.run(rx))
                .map_err(|e| ServiceError::Worker(e.to_string()))?;
            workers.push(handle);
            shards.push(Shard {
                tx,
                counters,
                latency,
            });
        }
        let shards = Arc::new(shards);
        let ingest = Arc::new(IngestCounters::default());

        let mut subscribers = Vec::new();
        {
            let shards = shards.clone();
            let ingest = ingest.clone();
            let fleet = fleet.clone();
            let overflow = config.overflow;
            let ownership = ownership.clone();
            let sub = session
                .declare_subscriber(keys::select::fleet_telemetry(&fleet))
                .callback(move |sample: Sample| {
                    let ctx = IngestContext {
                        fleet: &fleet,
                        shards: &shards,
                        ingest: &ingest,
                        overflow,
                        ownership: &*ownership,
                    };
                    on_telemetry(&sample, &ctx);
                })
                .await
                .map_err(zerr("telemetry subscriber"))?;
            subscribers.push(sub);
        }
        if let (true, Some(log)) = (config.log.truth, &log_sender) {
            for (selector, msg_path) in [
                (
                    keys::select::fleet_truth(&fleet),
                    shoal_protocol::GroundTruth::MSG_PATH,
                ),
                (
                    keys::select::fleet_reference(&fleet),
                    shoal_protocol::ReferencePath::MSG_PATH,
                ),
            ] {
                let log = log.clone();
                let inputs = inputs.clone();
                let fleet = fleet.clone();
                let sub = session
                    .declare_subscriber(selector)
                    .callback(move |sample: Sample| {
                        log_passthrough(&sample, msg_path, &log, &fleet, &inputs);
                    })
                    .await
                    .map_err(zerr("truth subscriber"))?;
                subscribers.push(sub);
            }
        }
        let queryable = {
            let shards = shards.clone();
            let fleet = fleet.clone();
            session
                .declare_queryable(keys::select::fleet_state(&fleet))
                .callback(move |query: Query| route_query(query, &fleet, &shards))
                .await
                .map_err(zerr("state queryable"))?
        };
        let token = session
            .liveliness()
            .declare_token(keys::estimator_alive(&fleet, &instance))
            .await
            .map_err(zerr("liveliness token"))?;

        let stop_stats = Arc::new(AtomicBool::new(false));
        let stats_thread = {
            let publisher = session
                .declare_publisher(keys::estimator_stats(&fleet, &instance))
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(zerr("statistics publisher"))?;
            let ingest = ingest.clone();
            let shards = shards.clone();
            let stop = stop_stats.clone();
            let log = log_sender.clone();
            let topic = log_sender.as_ref().map(|log| {
                log.register(
                    &keys::estimator_stats(&fleet, &instance),
                    EstimatorStatistics::MSG_PATH,
                )
            });
            let period = Duration::from_secs_f64(config.stats_period_s);
            let instance = config.instance.clone();
            let admission = admission.clone();
            let declarations = declarations.clone();
            std::thread::Builder::new()
                .name("shoal-stats".into())
                .spawn(move || {
                    let mut seq = 0u32;
                    let mut next = Instant::now() + period;
                    while !stop.load(Ordering::Relaxed) {
                        std::thread::sleep(Duration::from_millis(50).min(period));
                        if Instant::now() < next {
                            continue;
                        }
                        next += period;
                        let s = snapshot(&ingest, &shards, log.as_ref(), &admission, &declarations);
                        let now = wall_clock_ns();
                        let msg = EstimatorStatistics {
                            header: MsgHeader::new(now, seq),
                            instance: instance.clone(),
                            vehicles: s.vehicles as u32,
                            received: s.received,
                            decoded: s.decoded,
                            rejected_key: s.rejected_key,
                            rejected_truncated: s.rejected_truncated,
                            rejected_encapsulation: s.rejected_encapsulation,
                            rejected_oversize: s.rejected_oversize,
                            rejected_non_finite: s.rejected_non_finite,
                            rejected_invalid: s.rejected_invalid,
                            dropped_overflow: s.dropped_overflow,
                            dropped_late: s.dropped_late,
                            queue_depth: s.queue_depth as u32,
                            rejected_stamp: s.rejected_stamp,
                            dropped_duplicate: s.dropped_duplicate,
                            clock_resets: s.clock_resets,
                            dropped_refused: s.dropped_refused,
                            log_errors: s.log_errors,
                        };
                        seq = seq.wrapping_add(1);
                        let Ok(bytes) = encode(&msg) else { continue };
                        if let Err(e) = publisher.put(bytes.clone()).wait() {
                            warn!("publishing statistics: {e}");
                        }
                        if let (Some(log), Some(topic)) = (&log, topic) {
                            log.send(LogItem {
                                topic,
                                log_time_ns: now,
                                publish_time_ns: now,
                                payload: bytes,
                            });
                        }
                    }
                })
                .map_err(|e| ServiceError::Worker(e.to_string()))?
        };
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

/// What the telemetry callback needs.
struct IngestContext<'a> {
    fleet: &'a Id,
    shards: &'a [Shard],
    ingest: &'a IngestCounters,
    overflow: OverflowPolicy,
    ownership: &'a dyn OwnershipPolicy,
}

/// The telemetry subscriber callback: runs on Zenoh's threads, so it only routes (and
/// declares a new vehicle's input keys, once).
fn on_telemetry(sample: &Sample, ctx: &IngestContext<'_>) {
    let IngestContext {
        fleet,
        shards,
        ingest,
        overflow,
        ownership,
    } = *ctx;
    ingest.received.fetch_add(1, Ordering::Relaxed);
    let key = sample.key_expr().as_str();
    let (vehicle, kind) = match keys::parse(key) {
        Ok(ParsedKey::Vehicle {
            fleet: f,
            vehicle,
            stream: VehicleStream::Telemetry(kind),
        }) if f == fleet.as_str() => (vehicle, kind),
        _ => {
            ingest.rejected_key.fetch_add(1, Ordering::Relaxed);
            return;
        }
    };
    if !ownership.owns(fleet.as_str(), vehicle) {
        ingest.not_owned.fetch_add(1, Ordering::Relaxed);
        return;
    }
    let shard = &shards[shard_of(vehicle, shards.len())];
    let item = WorkItem::Telemetry(Arrival {
        vehicle: vehicle.into(),
        kind,
        payload: sample.payload().to_bytes().into_owned(),
        receive_ns: wall_clock_ns(),
    });
    shard.counters.queue_depth.fetch_add(1, Ordering::Relaxed);
    match shard.tx.try_send(item) {
        Ok(()) => {}
        Err(TrySendError::Full(item)) => match overflow {
            OverflowPolicy::Block => {
                ingest.queue_full_waits.fetch_add(1, Ordering::Relaxed);
                if shard.tx.send(item).is_err() {
                    shard.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
                }
            }
            OverflowPolicy::Drop => {
                shard.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
                ingest.dropped_overflow.fetch_add(1, Ordering::Relaxed);
            }
        },
        Err(TrySendError::Disconnected(_)) => {
            // Only during shutdown, after the worker stopped.
            shard.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
        }
    }
}

/// Truth and reference paths are only logged (when they decode: a foreign payload would
/// make the channel unreadable for ros2 decoders).
fn log_passthrough(
    sample: &Sample,
    msg_path: &'static str,
    log: &LogSender,
    fleet: &Id,
    inputs: &DeclaredInputs,
) {
    if let Ok(ParsedKey::Vehicle {
        fleet: f,
        vehicle,
        stream,
    }) = keys::parse(sample.key_expr().as_str())
        && f == fleet.as_str()
    {
        match stream {
            VehicleStream::Truth => inputs.seen(vehicle, Input::Truth),
            VehicleStream::Reference => inputs.seen(vehicle, Input::Reference),
            _ => {}
        }
    }
    let payload = sample.payload().to_bytes().into_owned();
    let stamp_ns = match msg_path {
        p if p == shoal_protocol::GroundTruth::MSG_PATH => {
            shoal_protocol::decode::<shoal_protocol::GroundTruth>(&payload)
                .map(|m| m.header.stamp.as_ns())
        }
        _ => shoal_protocol::decode::<shoal_protocol::ReferencePath>(&payload)
            .map(|m| m.header.stamp.as_ns()),
    };
    let Ok(stamp_ns) = stamp_ns else { return };
    log.send(LogItem {
        topic: log.register(sample.key_expr().as_str(), msg_path),
        log_time_ns: wall_clock_ns(),
        publish_time_ns: stamp_ns,
        payload,
    });
}

/// A state query for one vehicle goes to its worker; a wildcard query to every worker
/// (the query completes when the last worker drops its copy).
fn route_query(query: Query, fleet: &Id, shards: &[Shard]) {
    match keys::parse(query.key_expr().as_str()) {
        Ok(ParsedKey::Vehicle {
            fleet: f, vehicle, ..
        }) if f == fleet.as_str() => {
            let shard = &shards[shard_of(vehicle, shards.len())];
            let _ = shard.tx.try_send(WorkItem::Query(query));
        }
        _ => {
            for shard in shards {
                let _ = shard.tx.try_send(WorkItem::Query(query.clone()));
            }
        }
    }
}

/// A vehicle's log topics, registered with the logger when the vehicle is created.
struct VehicleTopics {
    /// Indexed by `TelemetryKind::index`.
    telemetry: Vec<TopicId>,
    /// One per model, in model order.
    estimate: Vec<TopicId>,
    innovation: Vec<TopicId>,
    coefficients: TopicId,
    stats: TopicId,
}

struct VehicleState {
    pipeline: VehiclePipeline,
    /// `None` when logging is off.
    topics: Option<VehicleTopics>,
    coefficients_topic: Arc<str>,
    /// Estimate keys, one per model in model order; these and the coefficient and
    /// statistics keys are declared (module `routes`) and undeclared on eviction.
    estimate_keys: Vec<KeyExpr<'static>>,
    /// Declared when the vehicle first publishes coefficients (identification on).
    coefficients_key: Option<KeyExpr<'static>>,
    stats_key: KeyExpr<'static>,
    state_key: String,
    latency: LatencyHistogram,
    last_seen: Instant,
    stats_seq: u32,
    /// `vehicle{id=...}`, entered around the vehicle's message handling, so that what the
    /// filters log (a reset, say) names the vehicle.
    span: tracing::Span,
}

enum Slot {
    Running(Box<VehicleState>),
    /// The pipeline could not be built (reported once); messages are counted and dropped.
    /// Held like a running vehicle (its `max_vehicles` place) until idle, then forgotten.
    Unusable {
        last_seen: Instant,
    },
}

struct Worker {
    index: usize,
    fleet: Id,
    config: Arc<ServiceConfig>,
    pipeline_config: PipelineConfig,
    session: zenoh::Session,
    declarations: Arc<Declarations>,
    inputs: Arc<DeclaredInputs>,
    admission: Arc<Admission>,
    counters: Arc<WorkerCounters>,
    latency: Arc<Mutex<LatencyHistogram>>,
    /// Flushed whenever the input queue runs empty (and by housekeeping).
    log: Option<LogBatcher>,
    /// Looked up twice per message: foldhash, seeded per process (the ids come from the
    /// network), in place of SipHash.
    vehicles: HashMap<String, Slot, foldhash::fast::RandomState>,
    descriptions: DescriptionCache,
    /// Counters of the vehicles evicted so far (the instance totals include them).
    evicted: PipelineCounters,
    /// With a neural model: the buffers of batched prediction across vehicles.
    neural_batch: Option<NeuralBatch>,
}

/// One telemetry message on a worker's queue.
struct Arrival {
    /// The vehicle id, parsed from the key once, in the subscriber callback.
    vehicle: Box<str>,
    kind: TelemetryKind,
    payload: Vec<u8>,
    receive_ns: u64,
}

/// Most messages a worker takes off its queue for one batched neural prediction. Batches
/// form only from what is already queued (a worker never waits to fill one). The cap bounds
/// what the batch's first messages wait for the others' predictions: at most 32, about
/// 0.3 ms of the default ensemble's batched evaluations on this project's 2-core machine
/// (the last message waits about as long as it would without the batch).
const NEURAL_BATCH_MAX: usize = 32;

impl Worker {
    fn run(mut self, rx: Receiver<WorkItem>) {
        let period = Duration::from_secs_f64(self.config.stats_period_s);
        let mut next_housekeeping = Instant::now() + period;
        let mut outputs = Vec::new();
        let mut batch = Vec::with_capacity(NEURAL_BATCH_MAX);
        // An item taken off the queue while gathering a batch, handled next.
        let mut held = None;
        loop {
            let item = match held.take() {
                Some(item) => Ok(item),
                None => match rx.try_recv() {
                    Ok(item) => Ok(item),
                    Err(TryRecvError::Empty) => {
                        // About to wait: hand the logger what this worker has collected.
                        if let Some(log) = &mut self.log {
                            log.flush();
                        }
                        let timeout = next_housekeeping.saturating_duration_since(Instant::now());
                        rx.recv_timeout(timeout)
                    }
                    Err(TryRecvError::Disconnected) => Err(RecvTimeoutError::Disconnected),
                },
            };
            match item {
                Ok(WorkItem::Telemetry(first)) => {
                    self.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
                    if self.neural_batch.is_none() {
                        self.handle(first, &mut outputs);
                    } else {
                        // Whatever else is queued, up to the cap, goes in the same batch.
                        batch.push(first);
                        while batch.len() < NEURAL_BATCH_MAX {
                            match rx.try_recv() {
                                Ok(WorkItem::Telemetry(next)) => {
                                    self.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
                                    batch.push(next);
                                }
                                Ok(other) => {
                                    held = Some(other);
                                    break;
                                }
                                Err(_) => break,
                            }
                        }
                        self.handle_batch(&mut batch, &mut outputs);
                    }
                }
                Ok(WorkItem::Query(query)) => self.answer(&query),
                Ok(WorkItem::Stop) | Err(RecvTimeoutError::Disconnected) => break,
                Err(RecvTimeoutError::Timeout) => {}
            }
            if Instant::now() >= next_housekeeping {
                self.housekeeping();
                next_housekeeping = Instant::now() + period;
            }
        }
        self.housekeeping();
        debug!(worker = self.index, "worker stopped");
    }

    /// Decodes one message (counting a rejection; `None`), creates its vehicle on first
    /// sight and screens its stamp (a message the screen rejects is logged, not handled;
    /// the pipeline counts it).
    fn admit(&mut self, arrival: &Arrival) -> Option<(Telemetry, Screened)> {
        let vehicle = &*arrival.vehicle;
        let msg = match Telemetry::decode(arrival.kind, &arrival.payload) {
            Ok(m) => m,
            Err(e) => {
                self.counters.reject(e.reason());
                debug!(vehicle, kind = %arrival.kind, "rejected: {e}");
                return None;
            }
        };
        self.counters.decoded.fetch_add(1, Ordering::Relaxed);
        if !self.vehicles.contains_key(vehicle) {
            if !self.admission.take() {
                // Not held: its next message tries again (room frees when vehicles leave).
                return None;
            }
            let slot = self.create(vehicle);
            self.vehicles.insert(vehicle.to_owned(), slot);
        }
        let verdict = match self.vehicles.get_mut(vehicle) {
            Some(Slot::Running(state)) => {
                let _enter = state.span.enter();
                state.pipeline.screen(&msg, arrival.receive_ns)
            }
            _ => Screened::Accept,
        };
        Some((msg, verdict))
    }

    fn handle(&mut self, arrival: Arrival, outputs: &mut Vec<PipelineOutput>) {
        if let Some((msg, verdict)) = self.admit(&arrival) {
            self.run_pipeline(arrival, &msg, verdict, outputs);
        }
    }

    /// Handles a batch of messages in their order, after one batched prediction of the
    /// neural filters of the vehicles they reach (`neural_batch_candidates`,
    /// `predict_neural_batch`): the same results as handling them one by one, with the
    /// network's weights loaded once per group of vehicles.
    fn handle_batch(&mut self, batch: &mut Vec<Arrival>, outputs: &mut Vec<PipelineOutput>) {
        let msgs: Vec<Option<(Telemetry, Screened)>> =
            batch.iter().map(|a| self.admit(a)).collect();
        let vehicles = &mut self.vehicles;
        let picked = neural_batch_candidates(
            batch.iter().zip(&msgs).map(|(a, m)| {
                // Only what is handled as is: a rejected message leaves the filters alone,
                // and a clock reset is not batched.
                let handled = m
                    .as_ref()
                    .and_then(|(msg, v)| (*v == Screened::Accept).then_some(msg));
                (&*a.vehicle, handled)
            }),
            |vehicle, _, msg| match vehicles.get_mut(*vehicle) {
                Some(Slot::Running(state)) => Some(state.pipeline.neural_step(msg)),
                _ => None,
            },
        );
        if picked.len() > 1 {
            // The picked vehicles' states are taken out of the map for the batch (disjoint
            // borrows) and put back.
            let mut taken = Vec::with_capacity(picked.len());
            for (vehicle, i) in picked {
                if let Some((key, Slot::Running(state))) = self.vehicles.remove_entry(vehicle) {
                    taken.push((key, state, i));
                }
            }
            let mut due: Vec<(&mut VehiclePipeline, &Telemetry)> = taken
                .iter_mut()
                .filter_map(|(_, state, i)| Some((&mut state.pipeline, &msgs[*i].as_ref()?.0)))
                .collect();
            let buffers = self
                .neural_batch
                .as_mut()
                .expect("batching only with a neural model");
            predict_neural_batch(&mut due, buffers);
            drop(due);
            for (key, state, _) in taken {
                self.vehicles.insert(key, Slot::Running(state));
            }
        }
        for (arrival, msg) in batch.drain(..).zip(msgs) {
            if let Some((msg, verdict)) = msg {
                self.run_pipeline(arrival, &msg, verdict, outputs);
            }
        }
    }

    /// Runs an admitted message through its vehicle's pipeline as screened (counting it as
    /// unusable when the pipeline could not be built): logs it, and publishes and logs
    /// what the pipeline outputs.
    fn run_pipeline(
        &mut self,
        arrival: Arrival,
        msg: &Telemetry,
        verdict: Screened,
        outputs: &mut Vec<PipelineOutput>,
    ) {
        let Arrival {
            vehicle,
            kind,
            payload,
            receive_ns,
        } = arrival;
        let state = match self.vehicles.get_mut(&*vehicle) {
            Some(Slot::Running(state)) => state,
            Some(Slot::Unusable { last_seen }) => {
                *last_seen = Instant::now();
                self.counters
                    .unusable_vehicle_messages
                    .fetch_add(1, Ordering::Relaxed);
                return;
            }
            None => return,
        };
        let _enter = state.span.enter();
        state.last_seen = Instant::now();
        let stamp_ns = msg.stamp_ns();
        if let (Some(log), Some(topics)) = (&mut self.log, &state.topics) {
            log.push(LogItem {
                topic: topics.telemetry[kind.index()],
                log_time_ns: receive_ns,
                publish_time_ns: stamp_ns,
                payload,
            });
        }
        outputs.clear();
        state.pipeline.handle_screened(verdict, msg, outputs);
        for out in outputs.drain(..) {
            match out {
                PipelineOutput::Estimate {
                    model,
                    estimate,
                    trigger_stamp_ns,
                } => {
                    let Ok(bytes) = encode(&*estimate) else {
                        continue;
                    };
                    if let Err(e) = put(&self.session, &state.estimate_keys[model], bytes.clone()) {
                        warn!("publishing estimate: {e}");
                    }
                    let now = wall_clock_ns();
                    let latency_ns = estimate_latency_ns(now, trigger_stamp_ns, receive_ns);
                    state.latency.record(latency_ns);
                    self.latency
                        .lock()
                        .expect("never poisoned: no panics while held")
                        .record(latency_ns);
                    self.counters.estimates.fetch_add(1, Ordering::Relaxed);
                    if let (Some(log), Some(topics)) = (&mut self.log, &state.topics) {
                        log.push(LogItem {
                            topic: topics.estimate[model],
                            log_time_ns: now,
                            publish_time_ns: estimate.header.stamp.as_ns(),
                            payload: bytes,
                        });
                    }
                }
                // Logged only: one per update and model is too much traffic to publish.
                PipelineOutput::Innovation { model, innovation } => {
                    let (Some(log), Some(topics)) = (&mut self.log, &state.topics) else {
                        continue;
                    };
                    if let Ok(bytes) = encode(&innovation) {
                        log.push(LogItem {
                            topic: topics.innovation[model],
                            log_time_ns: receive_ns,
                            publish_time_ns: innovation.header.stamp.as_ns(),
                            payload: bytes,
                        });
                    }
                }
                PipelineOutput::Coefficients { coefficients, .. } => {
                    let Ok(bytes) = encode(&coefficients) else {
                        continue;
                    };
                    // Declared on first use: only vehicles with identification publish here.
                    let key = state.coefficients_key.get_or_insert_with(|| {
                        self.declarations
                            .declare(state.coefficients_topic.to_string())
                    });
                    if let Err(e) = put(&self.session, key, bytes.clone()) {
                        warn!("publishing coefficients: {e}");
                    }
                    if let (Some(log), Some(topics)) = (&mut self.log, &state.topics) {
                        log.push(LogItem {
                            topic: topics.coefficients,
                            log_time_ns: wall_clock_ns(),
                            publish_time_ns: coefficients.header.stamp.as_ns(),
                            payload: bytes,
                        });
                    }
                }
            }
        }
    }

    fn create(&mut self, vehicle: &str) -> Slot {
        let span = tracing::info_span!("vehicle", id = %vehicle);
        let _enter = span.enter();
        let id = Id::new(vehicle).expect("parsed keys hold valid ids");
        let description = match self.descriptions.get(&self.config.vehicles, vehicle) {
            Ok(d) => d,
            Err(e) => {
                warn!("vehicle ignored: {e}");
                return Slot::Unusable {
                    last_seen: Instant::now(),
                };
            }
        };
        let pipeline = match VehiclePipeline::new(id.clone(), description, &self.pipeline_config) {
            Ok(p) => p,
            Err(e) => {
                warn!("vehicle ignored: {e}");
                return Slot::Unusable {
                    last_seen: Instant::now(),
                };
            }
        };
        let estimate_topics: Vec<String> = (0..pipeline.models().len())
            .map(|i| keys::estimate(&self.fleet, &id, pipeline.model_id(i)))
            .collect();
        let coefficients_topic = keys::coefficients(&self.fleet, &id);
        let stats_topic = keys::vehicle_stats(&self.fleet, &id);
        self.inputs.admit(&id);
        let key_expr = |key: &String| self.declarations.declare(key.clone());
        let estimate_keys = estimate_topics.iter().map(key_expr).collect();
        let stats_key = key_expr(&stats_topic);
        debug!(models = ?pipeline.models(), worker = self.index, "new vehicle");
        self.counters.vehicles.fetch_add(1, Ordering::Relaxed);
        let topics = self.log.as_ref().map(|log| VehicleTopics {
            telemetry: TelemetryKind::ALL
                .iter()
                .map(|&k| {
                    log.register(
                        &keys::telemetry(&self.fleet, &id, k),
                        Telemetry::msg_path(k),
                    )
                })
                .collect(),
            estimate: estimate_topics
                .iter()
                .map(|t| log.register(t, shoal_protocol::Estimate::MSG_PATH))
                .collect(),
            innovation: (0..pipeline.models().len())
                .map(|i| {
                    log.register(
                        &keys::innovation(&self.fleet, &id, pipeline.model_id(i)),
                        shoal_protocol::Innovation::MSG_PATH,
                    )
                })
                .collect(),
            coefficients: log.register(&coefficients_topic, shoal_protocol::Coefficients::MSG_PATH),
            stats: log.register(&stats_topic, VehicleStatistics::MSG_PATH),
        });
        Slot::Running(Box::new(VehicleState {
            topics,
            coefficients_topic: coefficients_topic.into(),
            estimate_keys,
            coefficients_key: None,
            stats_key,
            state_key: keys::vehicle_state(&self.fleet, &id),
            latency: LatencyHistogram::default(),
            last_seen: Instant::now(),
            stats_seq: 0,
            span: span.clone(),
            pipeline,
        }))
    }

    fn answer(&self, query: &Query) {
        let selector = query.key_expr();
        let mut answered = false;
        for slot in self.vehicles.values() {
            let Slot::Running(state) = slot else { continue };
            let Ok(key) = zenoh::key_expr::KeyExpr::try_from(state.state_key.as_str()) else {
                continue;
            };
            if !selector.intersects(&key) {
                continue;
            }
            for estimate in state.pipeline.current_estimates() {
                if let Ok(bytes) = encode(&estimate) {
                    answered |= query.reply(key.clone(), bytes).wait().is_ok();
                }
            }
        }
        if !answered && is_single_vehicle(selector.as_str()) {
            // Only the owning worker sees a single-vehicle query: tell the client why.
            let _ = query
                .reply_err("no estimate: vehicle unknown or not initialised")
                .wait();
        }
    }

    fn housekeeping(&mut self) {
        let idle = Duration::from_secs_f64(self.config.idle_timeout_s);
        let now = wall_clock_ns();
        let mut total = self.evicted;
        let mut evict = Vec::new();
        for (vehicle, slot) in &mut self.vehicles {
            let state = match slot {
                Slot::Running(state) => state,
                Slot::Unusable { last_seen } => {
                    if last_seen.elapsed() >= idle {
                        evict.push(vehicle.clone());
                    }
                    continue;
                }
            };
            let c = state.pipeline.counters();
            total.add(&c);
            if state.last_seen.elapsed() >= idle {
                evict.push(vehicle.clone());
                continue;
            }
            let msg = VehicleStatistics {
                header: MsgHeader::new(now, state.stats_seq),
                messages: c.messages,
                accepted: c.accepted,
                gated: c.gated,
                invalid: c.invalid,
                late_dropped: c.late_dropped,
                late_applied: c.late_applied,
                latency_p50_ms: state.latency.quantile_ms(0.5),
                latency_p99_ms: state.latency.quantile_ms(0.99),
                rejected_stamp: c.rejected_stamp,
                duplicates: c.duplicates,
                clock_resets: c.clock_resets,
            };
            state.stats_seq = state.stats_seq.wrapping_add(1);
            let Ok(bytes) = encode(&msg) else { continue };
            if let Err(e) = put(&self.session, &state.stats_key, bytes.clone()) {
                warn!(vehicle, "publishing vehicle statistics: {e}");
            }
            if let (Some(log), Some(topics)) = (&mut self.log, &state.topics) {
                log.push(LogItem {
                    topic: topics.stats,
                    log_time_ns: now,
                    publish_time_ns: now,
                    payload: bytes,
                });
            }
        }
        for vehicle in evict {
            let Some(slot) = self.vehicles.remove(&vehicle) else {
                continue;
            };
            self.admission.release();
            let Slot::Running(state) = slot else { continue };
            self.evicted.add(&state.pipeline.counters());
            let VehicleState {
                estimate_keys,
                coefficients_key,
                stats_key,
                topics,
                ..
            } = *state;
            if let (Some(log), Some(t)) = (&mut self.log, topics) {
                log.retire(
                    t.telemetry
                        .into_iter()
                        .chain(t.estimate)
                        .chain(t.innovation)
                        .chain([t.coefficients, t.stats]),
                );
            }
            self.inputs.forget(&vehicle);
            self.declarations.undeclare(
                estimate_keys
                    .into_iter()
                    .chain(coefficients_key)
                    .chain([stats_key]),
            );
            self.counters.vehicles.fetch_sub(1, Ordering::Relaxed);
            info!(vehicle, "vehicle idle: filters forgotten");
        }
        let c = &self.counters;
        c.dropped_late.store(total.late_dropped, Ordering::Relaxed);
        c.rejected_stamp
            .store(total.rejected_stamp, Ordering::Relaxed);
        c.dropped_duplicate
            .store(total.duplicates, Ordering::Relaxed);
        c.clock_resets.store(total.clock_resets, Ordering::Relaxed);
        if let Some(log) = &mut self.log {
            log.flush();
        }
    }
}

/// Publishes on one of a vehicle's keys, `Block` (estimates must not be lost).
///
/// The keys are declared key expressions, not `Publisher`s: a `Publisher` sends an interest
/// whose final reply drops every cached route of the session, once per declaration, which at
/// a thousand vehicles arriving together kept the routes uncached (module `routes`).
fn put(session: &zenoh::Session, key: &KeyExpr<'static>, bytes: Vec<u8>) -> zenoh::Result<()> {
    session
        .put(key, bytes)
        .congestion_control(CongestionControl::Block)
        .wait()
}

fn is_single_vehicle(selector: &str) -> bool {
    !selector.contains('*')
}
