//! A worker thread: owns its shard's vehicles outright (no lock shared with other
//! workers) in a [`Fleet`], decodes their telemetry, hands it to the fleet, answers state
//! queries, and sweeps the fleet (statistics, idle vehicles) every `stats_period_s`.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shoal_protocol::{Id, Telemetry, encode};
use tracing::debug;
use zenoh::Wait;
use zenoh::query::Query;

use super::sinks::{CountersSink, Key, LogSink, ZenohSink};
use super::{Shard, WorkItem, monotonic_ns, wall_clock_ns};
use crate::ServiceError;
use crate::admission::Admission;
use crate::config::ServiceConfig;
use crate::fleet::{Fleet, FleetRules, OutputClock, Received, Statistics};
use crate::logger::LogSender;
use crate::pipeline::{NEURAL_BATCH_MAX, PipelineConfig};
use crate::routes::{Declarations, DeclaredInputs};
use crate::stats::{LatencyHistogram, WorkerCounters};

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

/// The live sinks, in the order each record reaches them.
type LiveSink = (ZenohSink, CountersSink, Option<LogSink>);

/// Starts `config.worker_count()` workers, each behind a bounded queue of
/// `queue_capacity` items: the shards the ingest routes to, and the threads.
pub(super) fn spawn_workers(
    ctx: &WorkerContext<'_>,
) -> Result<(Vec<Shard>, Vec<std::thread::JoinHandle<()>>), ServiceError> {
    let n = ctx.config.worker_count();
    let mut shards = Vec::with_capacity(n);
    let mut workers = Vec::with_capacity(n);
    let rules = FleetRules {
        idle_ns: seconds_to_ns(ctx.config.idle_timeout_s),
        statistics: Statistics::Sweep,
        output_clock: OutputClock::Wall,
    };
    for index in 0..n {
        let (tx, rx) = std::sync::mpsc::sync_channel(ctx.config.queue_capacity);
        let counters = Arc::new(WorkerCounters::default());
        let latency = Arc::new(Mutex::new(LatencyHistogram::default()));
        let sink = (
            ZenohSink {
                session: ctx.session.clone(),
                fleet: ctx.fleet.clone(),
                declarations: ctx.declarations.clone(),
                inputs: ctx.inputs.clone(),
            },
            CountersSink {
                counters: counters.clone(),
                latency: latency.clone(),
            },
            ctx.log.map(|log| LogSink {
                log: log.batcher(),
                fleet: ctx.fleet.clone(),
            }),
        );
        let worker = Worker {
            index,
            period: Duration::from_secs_f64(ctx.config.stats_period_s),
            counters: counters.clone(),
            fleet: Fleet::new(
                rules,
                ctx.config.vehicles.clone(),
                ctx.pipeline_config.clone(),
                Some(ctx.admission.clone()),
            ),
            sink,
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

/// Seconds of a validated setting as nanoseconds.
fn seconds_to_ns(s: f64) -> u64 {
    (s * 1e9).round().max(1.0) as u64
}

struct Worker {
    index: usize,
    period: Duration,
    counters: Arc<WorkerCounters>,
    fleet: Fleet<Key, LiveSink>,
    sink: LiveSink,
}

/// One telemetry message on a worker's queue.
pub(super) struct Arrival {
    /// The vehicle id, parsed from the key once, in the subscriber callback.
    pub(super) vehicle: Box<str>,
    pub(super) kind: shoal_protocol::TelemetryKind,
    pub(super) payload: Vec<u8>,
    pub(super) receive_ns: u64,
}

impl Worker {
    fn run(mut self, rx: Receiver<WorkItem>) {
        let mut next_sweep = Instant::now() + self.period;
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
                        self.flush_log();
                        let timeout = next_sweep.saturating_duration_since(Instant::now());
                        rx.recv_timeout(timeout)
                    }
                    Err(TryRecvError::Disconnected) => Err(RecvTimeoutError::Disconnected),
                },
            };
            match item {
                Ok(WorkItem::Telemetry(first)) => {
                    // Whatever else is queued, up to the cap, goes in the same run (with a
                    // neural model, one batched prediction; the worker never waits for it).
                    self.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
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
                    let received: Vec<Received<Key>> =
                        batch.drain(..).filter_map(|a| self.decode(a)).collect();
                    self.fleet.handle_all(received, &mut self.sink);
                }
                Ok(WorkItem::Query(query)) => self.answer(&query),
                Ok(WorkItem::Stop) | Err(RecvTimeoutError::Disconnected) => break,
                Err(RecvTimeoutError::Timeout) => {}
            }
            if Instant::now() >= next_sweep {
                self.sweep();
                next_sweep = Instant::now() + self.period;
            }
        }
        self.sweep();
        debug!(worker = self.index, "worker stopped");
    }

    /// Decodes one message (`None`, counted, when it is rejected).
    fn decode(&self, arrival: Arrival) -> Option<Received<Key>> {
        let telemetry = match Telemetry::decode(arrival.kind, &arrival.payload) {
            Ok(m) => m,
            Err(e) => {
                self.counters.reject(e.reason());
                debug!(vehicle = &*arrival.vehicle, kind = %arrival.kind, "rejected: {e}");
                return None;
            }
        };
        self.counters.decoded.fetch_add(1, Ordering::Relaxed);
        Some(Received {
            key: arrival.vehicle,
            telemetry,
            raw: Some(arrival.payload),
            receive_ns: arrival.receive_ns,
            seen_ns: monotonic_ns(),
            index: 0,
        })
    }

    fn answer(&self, query: &Query) {
        let selector = query.key_expr();
        let mut answered = false;
        for (_, pipeline, (zenoh, ..)) in self.fleet.running() {
            let Some(v) = zenoh else { continue };
            let Ok(key) = zenoh::key_expr::KeyExpr::try_from(v.state_key.as_str()) else {
                continue;
            };
            if !selector.intersects(&key) {
                continue;
            }
            for estimate in pipeline.current_estimates() {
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

    /// Statistics of every vehicle, idle ones forgotten, the counters the instance
    /// statistics read brought up to date, the log batch handed over.
    fn sweep(&mut self) {
        self.fleet
            .sweep(wall_clock_ns(), monotonic_ns(), &mut self.sink);
        let total = self.fleet.counters();
        let c = &self.counters;
        c.dropped_late.store(total.late_dropped, Ordering::Relaxed);
        c.rejected_stamp
            .store(total.rejected_stamp, Ordering::Relaxed);
        c.dropped_duplicate
            .store(total.duplicates, Ordering::Relaxed);
        c.clock_resets.store(total.clock_resets, Ordering::Relaxed);
        self.flush_log();
    }

    fn flush_log(&mut self) {
        if let Some(log) = &mut self.sink.2 {
            log.log.flush();
        }
    }
}

fn is_single_vehicle(selector: &str) -> bool {
    !selector.contains('*')
}
