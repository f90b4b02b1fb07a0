//! The live service's sinks: Zenoh publications, the worker's share of the instance
//! counters, and the MCAP logger. A worker's fleet writes to `(ZenohSink, CountersSink,
//! Option<LogSink>)`, in that order: an estimate is published before it is counted.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use shoal_protocol::{Id, Message, TelemetryKind, keys};
use tracing::warn;
use zenoh::Wait;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;

use crate::fleet::{Emitted, Record, Sink};
use crate::logger::{LogBatcher, LogItem, TopicId};
use crate::pipeline::VehiclePipeline;
use crate::routes::{Declarations, DeclaredInputs};
use crate::stats::{LatencyHistogram, WorkerCounters};

/// The live fleet's key: the vehicle id (one fleet per service).
pub(super) type Key = Box<str>;

/// Publishes estimates, coefficients and per-vehicle statistics on the vehicle's keys.
pub(super) struct ZenohSink {
    pub(super) session: zenoh::Session,
    pub(super) fleet: Id,
    pub(super) declarations: Arc<Declarations>,
    pub(super) inputs: Arc<DeclaredInputs>,
}

/// A running vehicle's keys: estimate (one per model, in model order), coefficient and
/// statistics keys are declared (module `routes`) and undeclared when it is forgotten.
pub(super) struct ZenohVehicle {
    estimate_keys: Vec<KeyExpr<'static>>,
    coefficients_topic: String,
    /// Declared when the vehicle first publishes coefficients (identification on).
    coefficients_key: Option<KeyExpr<'static>>,
    stats_key: KeyExpr<'static>,
    /// Where its state queries arrive.
    pub(super) state_key: String,
}

impl Sink<Key> for ZenohSink {
    /// `None`: the vehicle is unusable.
    type Vehicle = Option<ZenohVehicle>;

    fn open(
        &mut self,
        _: &Key,
        id: &Id,
        pipeline: Result<&VehiclePipeline, &str>,
    ) -> Self::Vehicle {
        let pipeline = pipeline.ok()?;
        self.inputs.admit(id);
        let estimate_keys = (0..pipeline.models().len())
            .map(|i| {
                self.declarations
                    .declare(keys::estimate(&self.fleet, id, pipeline.model_id(i)))
            })
            .collect();
        Some(ZenohVehicle {
            estimate_keys,
            coefficients_topic: keys::coefficients(&self.fleet, id),
            coefficients_key: None,
            stats_key: self
                .declarations
                .declare(keys::vehicle_stats(&self.fleet, id)),
            state_key: keys::vehicle_state(&self.fleet, id),
        })
    }

    fn write(&mut self, vehicle: &mut Self::Vehicle, e: &Emitted<'_>) {
        let Some(v) = vehicle else { return };
        let (key, what) = match e.record {
            Record::Estimate { model, .. } => (&v.estimate_keys[model], "estimate"),
            Record::Coefficients => {
                let key = v
                    .coefficients_key
                    .get_or_insert_with(|| self.declarations.declare(v.coefficients_topic.clone()));
                (&*key, "coefficients")
            }
            Record::VehicleStatistics { .. } => (&v.stats_key, "vehicle statistics"),
            // Logged only: one innovation per update and model is too much to publish.
            Record::Telemetry { .. } | Record::Innovation { .. } => return,
        };
        if let Err(e) = put(&self.session, key, e.bytes.to_vec()) {
            warn!("publishing {what}: {e}");
        }
    }

    fn close(&mut self, key: &Key, vehicle: Self::Vehicle, _: bool) {
        let Some(v) = vehicle else { return };
        self.inputs.forget(key);
        self.declarations.undeclare(
            v.estimate_keys
                .into_iter()
                .chain(v.coefficients_key)
                .chain([v.stats_key]),
        );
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

/// The worker's share of the instance statistics: vehicles held, estimates and their
/// latency, messages of unusable vehicles.
pub(super) struct CountersSink {
    pub(super) counters: Arc<WorkerCounters>,
    pub(super) latency: Arc<Mutex<LatencyHistogram>>,
}

impl Sink<Key> for CountersSink {
    type Vehicle = ();

    fn open(&mut self, _: &Key, _: &Id, pipeline: Result<&VehiclePipeline, &str>) {
        if pipeline.is_ok() {
            self.counters.vehicles.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn write(&mut self, _: &mut (), e: &Emitted<'_>) {
        match e.record {
            Record::Telemetry { usable: false, .. } => {
                self.counters
                    .unusable_vehicle_messages
                    .fetch_add(1, Ordering::Relaxed);
            }
            Record::Estimate { latency_ns, .. } => {
                self.latency
                    .lock()
                    .expect("never poisoned: no panics while held")
                    .record(latency_ns);
                self.counters.estimates.fetch_add(1, Ordering::Relaxed);
            }
            _ => {}
        }
    }

    fn close(&mut self, _: &Key, (): (), usable: bool) {
        if usable {
            self.counters.vehicles.fetch_sub(1, Ordering::Relaxed);
        }
    }
}

/// Hands the worker's records to the MCAP logger in batches (flushed whenever the
/// worker's queue runs empty, and by its housekeeping).
pub(super) struct LogSink {
    pub(super) log: LogBatcher,
    pub(super) fleet: Id,
}

/// A running vehicle's log channels, registered with the logger when it is created and
/// retired (their lookups freed) when it is forgotten.
pub(super) struct LogVehicle {
    /// Indexed by `TelemetryKind::index`.
    telemetry: Vec<TopicId>,
    /// One per model, in model order.
    estimate: Vec<TopicId>,
    innovation: Vec<TopicId>,
    coefficients: TopicId,
    stats: TopicId,
}

impl Sink<Key> for LogSink {
    /// `None`: the vehicle is unusable (its messages are counted, not logged).
    type Vehicle = Option<LogVehicle>;

    fn open(
        &mut self,
        _: &Key,
        id: &Id,
        pipeline: Result<&VehiclePipeline, &str>,
    ) -> Self::Vehicle {
        let pipeline = pipeline.ok()?;
        let fleet = &self.fleet;
        let log = &self.log;
        let models = 0..pipeline.models().len();
        Some(LogVehicle {
            telemetry: TelemetryKind::ALL
                .iter()
                .map(|&k| {
                    log.register(
                        &keys::telemetry(fleet, id, k),
                        shoal_protocol::Telemetry::msg_path(k),
                    )
                })
                .collect(),
            estimate: models
                .clone()
                .map(|i| {
                    log.register(
                        &keys::estimate(fleet, id, pipeline.model_id(i)),
                        shoal_protocol::Estimate::MSG_PATH,
                    )
                })
                .collect(),
            innovation: models
                .map(|i| {
                    log.register(
                        &keys::innovation(fleet, id, pipeline.model_id(i)),
                        shoal_protocol::Innovation::MSG_PATH,
                    )
                })
                .collect(),
            coefficients: log.register(
                &keys::coefficients(fleet, id),
                shoal_protocol::Coefficients::MSG_PATH,
            ),
            stats: log.register(
                &keys::vehicle_stats(fleet, id),
                shoal_protocol::VehicleStatistics::MSG_PATH,
            ),
        })
    }

    fn write(&mut self, vehicle: &mut Self::Vehicle, e: &Emitted<'_>) {
        let Some(t) = vehicle else { return };
        let topic = match e.record {
            Record::Telemetry { kind, .. } => t.telemetry[kind.index()],
            Record::Estimate { model, .. } => t.estimate[model],
            Record::Innovation { model } => t.innovation[model],
            Record::Coefficients => t.coefficients,
            Record::VehicleStatistics { .. } => t.stats,
        };
        self.log.push(LogItem {
            topic,
            log_time_ns: e.log_time_ns,
            publish_time_ns: e.publish_time_ns,
            payload: e.bytes.to_vec(),
        });
    }

    fn close(&mut self, _: &Key, vehicle: Self::Vehicle, _: bool) {
        let Some(t) = vehicle else { return };
        self.log.retire(
            t.telemetry
                .into_iter()
                .chain(t.estimate)
                .chain(t.innovation)
                .chain([t.coefficients, t.stats]),
        );
    }
}
