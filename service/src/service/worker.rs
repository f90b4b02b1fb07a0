//! A worker thread: owns its shard's vehicles outright (no lock shared with other
//! workers), decodes, screens and logs their telemetry, runs their pipelines, publishes and
//! logs what they output, and forgets them when idle.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shoal_protocol::keys;
use shoal_protocol::{Id, Message, Telemetry, TelemetryKind, VehicleStatistics, encode};
use tracing::{debug, info, warn};
use zenoh::Wait;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;

use super::{Shard, WorkItem, wall_clock_ns};
use crate::ServiceError;
use crate::admission::Admission;
use crate::config::{DescriptionCache, ServiceConfig};
use crate::logger::{LogBatcher, LogItem, LogSender, TopicId};
use crate::pipeline::{
    ModelKind, NEURAL_BATCH_MAX, NeuralBatch, PipelineConfig, PipelineCounters, PipelineOutput,
    VehiclePipeline, neural_batch_candidates, predict_neural_batch,
};
use crate::routes::{Declarations, DeclaredInputs};
use crate::screen::Screened;
use crate::stats::{LatencyHistogram, WorkerCounters, estimate_latency_ns};

/// What every worker of a service shares.
pub(super) struct WorkerContext<'a> {
    pub(super) fleet: &'a Id,
    pub(super) config: &'a Arc<ServiceConfig>,
    pub(super) pipeline_config: &'a PipelineConfig,
    pub(super) session: &'a zenoh::Session,
    pub(super) declarations: &'a Arc<Declarations>,
    pub(super) inputs: &'a Arc<DeclaredInputs>,
    pub(super) admission: &'a Arc<Admission>,
    pub(super) log: Option<&'a LogSender>,
}

/// Starts `config.worker_count()` workers, each behind a bounded queue of
/// `queue_capacity` items: the shards the ingest routes to, and the threads.
pub(super) fn spawn_workers(
    ctx: &WorkerContext<'_>,
) -> Result<(Vec<Shard>, Vec<std::thread::JoinHandle<()>>), ServiceError> {
    let n = ctx.config.worker_count();
    let mut shards = Vec::with_capacity(n);
    let mut workers = Vec::with_capacity(n);
    for index in 0..n {
        let (tx, rx) = std::sync::mpsc::sync_channel(ctx.config.queue_capacity);
        let counters = Arc::new(WorkerCounters::default());
        let latency = Arc::new(Mutex::new(LatencyHistogram::default()));
        let worker = Worker {
            index,
            fleet: ctx.fleet.clone(),
            config: ctx.config.clone(),
            pipeline_config: ctx.pipeline_config.clone(),
            session: ctx.session.clone(),
            declarations: ctx.declarations.clone(),
            inputs: ctx.inputs.clone(),
            admission: ctx.admission.clone(),
            counters: counters.clone(),
            latency: latency.clone(),
            log: ctx.log.map(LogSender::batcher),
            vehicles: HashMap::default(),
            descriptions: DescriptionCache::default(),
            evicted: PipelineCounters::default(),
            neural_batch: ctx
                .pipeline_config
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
    Ok((shards, workers))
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
pub(super) struct Arrival {
    /// The vehicle id, parsed from the key once, in the subscriber callback.
    pub(super) vehicle: Box<str>,
    pub(super) kind: TelemetryKind,
    pub(super) payload: Vec<u8>,
    pub(super) receive_ns: u64,
}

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
            let msg = state
                .pipeline
                .statistics(now, state.stats_seq, &state.latency);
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
